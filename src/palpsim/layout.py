"""The array layouts every kernel shares, in one low module.

Row indices of the folded constant vectors, the per-axis states, the kernel's
inputs and recorded channels and the measurement rows, as MuJoCo's
``mjmodel.h`` / ``mjdata.h`` are the one place every part reads its layouts
from. ``plant``, ``control``, ``simulate``, ``operator`` and ``device`` all
import them from here; none reads another's constants to build its own loop.
This module imports nothing of palpsim.
"""

# ============================================================ plant (plant.hifi)
# ---- state rows per axis
# (the fingertip's position and velocity are states of their own only with the
# silicone breast model in series, breast_model.contact = "silicone"; with the rigid
# contact the finger moves with the platform and the kernel writes x and v there)
X_POS, X_VEL, X_P1, X_SPOOL, X_SPOOL_RATE, X_ACC, X_FINGER_POS, X_FINGER_VEL = range(8)
N_STATE = 8
STATE_NAMES = ("position_m", "velocity_m_per_s", "head_pressure_pa", "spool_position",
               "spool_rate_per_s", "accel_filtered_m_per_s2", "finger_position_m",
               "finger_velocity_m_per_s")

# ---- folded plant constants (rows of the per-variant constant array)
(PC_A1, PC_A2, PC_AR, PC_HALF_STROKE, PC_V0, PC_RT, PC_PS, PC_P2, PC_PATM, PC_CQ,
 PC_B, PC_RLAM, PC_LAM_SLOPE, PC_EPS, PC_WN2, PC_2ZWN, PC_A_IN, PC_A_OUT, PC_A_WORK,
 PC_INV_MASS, PC_DAMP, PC_FC, PC_FS_MINUS_FC, PC_INV_VS2, PC_VEPS2, PC_K_STOP, PC_C_STOP,
 PC_INV_TAU_ACC, PC_FINGER_MASS, PC_VN, PC_INV_VSPAN, PC_VMIN_DEAD, PC_INV_1MB,
 # products folded once so that the derivative does not recompute them
 PC_F_OFF, PC_RQ_IN, PC_WORK_A1, PC_INV_1MB2, PC_V_MID, PC_VEPS, PC_RQ_OUT, PC_NRQ_IN,
 PC_NRQ_OUT, PC_NFC, PC_NFS_MINUS_FC,
 # RK4 over one plant step h of the two linear sub-systems, in closed form
 # (see rk4_linear_coefficients): spool stage positions s2..s4 and update, as
 # s_i = a s0 + b sd0 + g s_cmd ...
 PC_SP_S3A, PC_SP_S3B, PC_SP_S3G, PC_SP_S4A, PC_SP_S4B, PC_SP_S4G,
 PC_SP_SA, PC_SP_SB, PC_SP_SG, PC_SP_DA, PC_SP_DB, PC_SP_DG,
 # ... and the accelerometer filter: af1 = r af0 + sum c_i acc_i
 PC_AF_R, PC_AF_C1, PC_AF_C2, PC_AF_C3, PC_AF_C4,
 # the third axis (n_axes = 3, see docs/depth.md): 1 / mass of an x or y axis, which
 # carries the z cylinder as well; the z axis' force offset with the weight of its
 # moving parts (the kernel puts these in the lanes of those axes; 2 axes never read them)
 PC_INV_MASS_XY3, PC_F_OFF_Z,
 # the silicone breast model in series (plant.silicone; 0 = the rigid contact): its
 # tangential stiffness and damping (x, y), normal ones (z, put in the z lane like
 # PC_F_OFF_Z) and 1 / the fingertip's mass. In series PC_INV_MASS is the platform's
 # alone and PC_FINGER_MASS is 0 (the force sensor under the silicone reads its force)
 PC_K_SIL, PC_B_SIL, PC_K_SIL_Z, PC_B_SIL_Z, PC_INV_FINGER_MASS,
 # 1 = the head pressure is integrated by exponential RK4 about its own slope
 # (controller.plant_integrator = "etdrk4"), 0 = classical RK4 ("rk4")
 PC_ETD) = range(69)
N_PLANT_CONSTS = 69
GRAVITY_M_PER_S2 = 9.80665
"""Standard gravity: the z axis lifts its moving parts against it."""

# ========================================================= sensors (plant.sensors)
(SC_P_NOISE, SC_P_MAX, SC_ENC_RES, SC_INV_ENC_RES, SC_ACC_NOISE, SC_ACC_BIAS,
 SC_F_NOISE) = range(7)
N_SENSOR_CONSTS = 7
# noise channels per axis
NZ_P1, NZ_P2, NZ_ACC, NZ_FORCE = range(4)
N_NOISE = 4

# ===================================================== controller (control.dob)
(CC_A1, CC_A2, CC_AR, CC_PATM, CC_A_NOM, CC_BN, CC_Q, CC_KPN, CC_VN, CC_MHAT, CC_BHAT,
 CC_ALPHA_V, CC_TS, CC_FD_MIN, CC_FD_MAX, CC_LSB, CC_VMIN, CC_VMAX,
 # reciprocals, so that a tick multiplies instead of dividing
 CC_INV_TS, CC_INV_BN, CC_INV_KPN, CC_INV_LSB,
 # lump rendering (params.RenderingParams): method code, contact-velocity filter,
 # contact damper (damped: B_c; coupling: bc), coupling spring kc (0 = none),
 # passivity controller's damping cap
 CC_METHOD, CC_ALPHA_R, CC_B_CONTACT, CC_K_COUPLING, CC_PASS_MAX,
 # the z axis (n_axes = 3): its m_hat and the weight it compensates (m_hat_z g); the
 # tangential stiffness and friction coefficient of the depth bed's proxy
 CC_MHAT_Z, CC_GRAVITY_COMP_Z) = range(29)
N_CONTROL_CONSTS = 29

# rendering method codes (CC_METHOD), in the order of params.RENDERING_METHODS
RM_PAPER, RM_DAMPED, RM_PASSIVITY, RM_COUPLING = range(4)

# controller state per axis (CS_ENERGY: the passivity observer's port energy, kept in
# the row of axis 0: one port for all axes)
# the row CS_PROXY holds the bed's friction proxy (tissue.kernel.bed_contact): its x in
# the row of axis 0, its y in that of axis 1, 1.0 in that of axis 2 while in contact)
# the rows CS_GOD and CS_FRICTION hold the god-object g and the friction point p of the
# lump proxy (tissue.proxy), one coordinate per axis; CS_GOD_LUMP (row of axis 0) 1 + the
# index of the lump in contact, 0 for none
CS_FG_PREV, CS_U_PREV, CS_DHAT, CS_X_PREV, CS_VF, CS_STARTED, CS_VR, CS_ENERGY, \
    CS_PROXY, CS_GOD, CS_FRICTION, CS_GOD_LUMP = range(12)
N_CONTROL_STATE = 12

# controller outputs per axis
CO_VOLT, CO_FG, CO_FD, CO_FR, CO_VEL = range(5)
N_CONTROL_OUT = 5


# ================================================ measurement rows (messages)
# Row indices of Measurement.data (one column per axis).
HEAD_PRESSURE, ROD_PRESSURE, POSITION, ACCELERATION, FORCE_SENSOR = range(5)
N_CHANNELS = 5
CHANNEL_NAMES = ("head_pressure_pa", "rod_pressure_pa", "position_m",
                 "acceleration_m_per_s2", "force_sensor_n")

# ================================================ kernel I/O (simulate.kernel)
# operator / reference inputs per axis
IN_X, IN_F, IN_K, IN_B, IN_FREF, IN_VOLT = range(6)
N_INPUT = 6
INPUT_NAMES = ("intent_position_m", "intent_force_n", "finger_stiffness_n_per_m",
               "finger_damping_n_s_per_m", "force_reference_n", "voltage_override_v")

# recorded channels per axis
# (names and units of the one recording schema, palpsim.recording.CHANNELS)
(R_POS, R_VEL, R_P1, R_FG, R_SPOOL, R_FG_MEAS, R_FD, R_FR, R_VOLT, R_FSENS, R_FOP,
 R_POS_MEAS, R_ACC_MEAS, R_VEL_EST, R_P1_MEAS, R_P2_MEAS) = range(16)
N_REC = 16
REC_CHANNELS = (
    ("position_m", "m"), ("velocity_m_per_s", "m/s"), ("true_head_pressure_pa", "Pa"),
    ("generation_force_n", "N"), ("spool_position", "1"), ("measured_force_n", "N"),
    ("force_demand_n", "N"), ("reference_force_n", "N"), ("valve_voltage_v", "V"),
    ("force_sensor_n", "N"), ("operator_force_n", "N"), ("encoder_position_m", "m"),
    ("accelerometer_m_per_s2", "m/s^2"), ("velocity_estimate_m_per_s", "m/s"),
    ("head_pressure_pa", "Pa"), ("rod_pressure_pa", "Pa"),
)

"""Typed, frozen, SI-unit parameter sets of the simulated and real device.

Every field carries its unit in its name. Defaults are the ``takaiwa2014``
preset (see docs/parameters.md for the derivation); fields marked
``assumed=True`` are not given by the paper and should be replaced by values
identified on a real rig (``palpsim identify``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ._base import ParameterError, Params, choice, spec

ATM_PA = 101325.0


@dataclass(frozen=True, slots=True)
class CylinderParams(Params):
    """Low-friction cylinder (Airpel, 9.3 mm bore, 50 mm stroke)."""

    bore_m: float = spec(9.3e-3, gt=0.0, le=0.2)
    rod_diameter_m: float = spec(3.0e-3, assumed=True, gt=0.0, le=0.2)
    stroke_m: float = spec(50e-3, gt=0.0, le=2.0)
    dead_volume_m3: float = spec(0.2e-6, assumed=True, ge=0.0, le=1e-3)

    def validate(self) -> None:
        if not self.rod_diameter_m < self.bore_m:
            raise ParameterError(
                f"CylinderParams.rod_diameter_m: {self.rod_diameter_m!r} must be < bore_m "
                f"({self.bore_m!r})")

    @property
    def head_area_m2(self) -> float:
        return math.pi * self.bore_m**2 / 4.0

    @property
    def rod_area_m2(self) -> float:
        return math.pi * self.rod_diameter_m**2 / 4.0

    @property
    def annulus_area_m2(self) -> float:
        return self.head_area_m2 - self.rod_area_m2


@dataclass(frozen=True, slots=True)
class PneumaticParams(Params):
    """Supply, rod-side regulation, tube and gas properties (pressures absolute)."""

    supply_pressure_pa: float = spec(ATM_PA + 400e3, gt=ATM_PA, le=2e6)
    rod_pressure_pa: float = spec(ATM_PA + 200e3, gt=0.0, le=2e6)
    atmospheric_pressure_pa: float = spec(ATM_PA, gt=50e3, le=120e3)
    gas_temperature_k: float = spec(293.15, gt=200.0, le=400.0)
    gas_constant_j_per_kg_k: float = spec(287.0, gt=0.0, le=5000.0)
    filling_exponent: float = spec(1.4, assumed=True, ge=1.0, le=1.4)
    venting_exponent: float = spec(1.0, assumed=True, ge=1.0, le=1.4)
    work_exponent: float = spec(1.2, assumed=True, ge=1.0, le=1.4)
    tube_volume_m3: float = spec(1.5e-6, assumed=True, ge=0.0, le=1e-3)

    def validate(self) -> None:
        if not self.rod_pressure_pa <= self.supply_pressure_pa:
            raise ParameterError(
                f"PneumaticParams.rod_pressure_pa: {self.rod_pressure_pa!r} must be <= "
                f"supply_pressure_pa ({self.supply_pressure_pa!r})")


@dataclass(frozen=True, slots=True)
class ValveParams(Params):
    """Proportional 5/3 flow valve (FESTO MPYE-5-M5 class), ISO 6358 edges."""

    sonic_conductance_m3_per_s_pa: float = spec(3.9e-9, assumed=True, gt=0.0, le=1e-6)
    critical_pressure_ratio: float = spec(0.3, assumed=True, gt=0.0, lt=0.999)
    laminar_pressure_ratio: float = spec(0.995, assumed=True, gt=0.0, lt=1.0)
    underlap: float = spec(0.02, assumed=True, ge=0.0, le=0.5)
    spool_natural_frequency_hz: float = spec(100.0, assumed=True, gt=0.0, le=2000.0)
    spool_damping_ratio: float = spec(0.7, assumed=True, gt=0.0, le=5.0)
    neutral_voltage_v: float = spec(5.0, gt=0.0, le=100.0)
    full_scale_voltage_v: float = spec(10.0, gt=0.0, le=100.0)
    reference_density_kg_per_m3: float = spec(1.185, gt=0.0, le=100.0)
    reference_temperature_k: float = spec(293.15, gt=0.0, le=1000.0)

    def validate(self) -> None:
        if not self.laminar_pressure_ratio > self.critical_pressure_ratio:
            raise ParameterError(
                "ValveParams.laminar_pressure_ratio: must be > critical_pressure_ratio, got "
                f"{self.laminar_pressure_ratio!r} <= {self.critical_pressure_ratio!r}")
        if not self.neutral_voltage_v < self.full_scale_voltage_v:
            raise ParameterError(
                f"ValveParams.neutral_voltage_v: {self.neutral_voltage_v!r} must be < "
                f"full_scale_voltage_v ({self.full_scale_voltage_v!r})")


@dataclass(frozen=True, slots=True)
class DacParams(Params):
    """D/A converter driving the valve (12 bit over 0-10 V in the paper)."""

    bits: int = spec(12, integer=True, ge=1, le=24)
    min_voltage_v: float = spec(0.0, ge=-100.0, le=100.0)
    max_voltage_v: float = spec(10.0, ge=-100.0, le=100.0)

    def validate(self) -> None:
        if not self.max_voltage_v > self.min_voltage_v:
            raise ParameterError(
                f"DacParams.max_voltage_v: {self.max_voltage_v!r} must be > min_voltage_v "
                f"({self.min_voltage_v!r})")

    @property
    def lsb_v(self) -> float:
        return (self.max_voltage_v - self.min_voltage_v) / (2**self.bits - 1)


@dataclass(frozen=True, slots=True)
class SensorParams(Params):
    """Pressure sensors, wire encoder, accelerometer and optional force sensor."""

    pressure_noise_pa: float = spec(150.0, assumed=True, ge=0.0, le=1e5)
    pressure_max_pa: float = spec(1.0e6, assumed=True, gt=0.0, le=1e8)
    encoder_resolution_m: float = spec(10e-6, assumed=True, gt=0.0, le=1e-3)
    accel_noise_m_per_s2: float = spec(0.05, assumed=True, ge=0.0, le=100.0)
    accel_bias_m_per_s2: float = spec(0.02, assumed=True, ge=-100.0, le=100.0)
    accel_lag_s: float = spec(1.0e-3, assumed=True, gt=0.0, le=0.1)
    force_sensor_noise_n: float = spec(0.01, assumed=True, ge=0.0, le=10.0)
    seed: int = spec(2014, integer=True, ge=0, le=2**63 - 1)


@dataclass(frozen=True, slots=True)
class MechanicsParams(Params):
    """Piston + platform mechanics of one axis, Eq. (2), with end stops and friction."""

    moving_mass_kg: float = spec(0.12, assumed=True, gt=0.0, le=100.0)
    viscous_damping_n_s_per_m: float = spec(10.0, assumed=True, ge=0.0, le=1e4)
    coulomb_friction_n: float = spec(0.05, assumed=True, ge=0.0, le=100.0)
    stribeck_friction_n: float = spec(0.08, assumed=True, ge=0.0, le=100.0)
    stribeck_velocity_m_per_s: float = spec(5e-3, assumed=True, gt=0.0, le=10.0)
    friction_smoothing_velocity_m_per_s: float = spec(1e-3, assumed=True, gt=0.0, le=1.0)
    end_stop_stiffness_n_per_m: float = spec(2e5, assumed=True, gt=0.0, le=1e9)
    end_stop_damping_n_s_per_m: float = spec(100.0, assumed=True, ge=0.0, le=1e6)
    z_stage_mass_kg: float = spec(
        0.25, assumed=True, ge=0.0, le=100.0,
        doc="3 axes: the z cylinder, its valve and mount, carried by x and y")

    def validate(self) -> None:
        if self.stribeck_friction_n and self.stribeck_friction_n < self.coulomb_friction_n:
            raise ParameterError(
                "MechanicsParams.stribeck_friction_n: must be 0 (off) or >= coulomb_friction_n"
                f" ({self.coulomb_friction_n!r}), got {self.stribeck_friction_n!r}")


@dataclass(frozen=True, slots=True)
class OperatorParams(Params):
    """Fingertip impedance of the simulated operator (typical values, assumed)."""

    finger_mass_kg: float = spec(0.1, assumed=True, ge=0.0, le=10.0)
    finger_damping_n_s_per_m: float = spec(5.0, assumed=True, ge=0.0, le=1e4)
    finger_stiffness_n_per_m: float = spec(300.0, assumed=True, ge=0.0, le=1e6)
    grip_stiffness_n_per_m: float = spec(3000.0, assumed=True, ge=0.0, le=1e6,
                                         doc="stiffness of a hand holding the platform")
    grip_damping_n_s_per_m: float = spec(30.0, assumed=True, ge=0.0, le=1e4)


PLANT_INTEGRATORS = ("rk4", "etdrk4")
"""How the simulated plant is stepped (``[controller] plant_integrator``): classical RK4
of the whole state (``rk4``), or the same RK4 with the head pressure integrated
exponentially about its own slope dp1'/dp1 (``etdrk4``, Cox-Matthews), exact for the
chamber's stiff laminar band of the valve edges (docs/simulation.md)."""


@dataclass(frozen=True, slots=True)
class ControllerParams(Params):
    """Discrete controller: DOB force control, compensation, rates, limits."""

    control_period_s: float = spec(5e-3, gt=0.0, le=0.1)
    plant_step_s: float = spec(1e-3, gt=0.0, le=0.01)
    plant_integrator: str = choice(
        "etdrk4", PLANT_INTEGRATORS,
        doc="rk4 | etdrk4: how the simulated plant is stepped (docs/simulation.md)")
    nominal_time_constant_s: float = spec(0.0597, gt=0.0, le=10.0,
                                          doc="Tpn: calibrated, see docs/parameters.md")
    nominal_gain_n_per_v: float = spec(86.42, gt=0.0, le=1e5,
                                       doc="Kpn = Tpn * Kp/Tp of the linearised plant")
    q_time_constant_s: float = spec(0.010, gt=0.0, le=10.0, doc="Tq of Q(s) = 1/(1+Tq s)")
    mass_compensation_kg: float = spec(0.12, ge=0.0, le=100.0, doc="m_hat, 0 = off")
    z_mass_compensation_kg: float = spec(
        0.12, ge=0.0, le=100.0,
        doc="3 axes: m_hat of z, and the weight m_hat_z g the z demand adds")
    damping_compensation_n_s_per_m: float = spec(10.0, ge=0.0, le=1e4, doc="b_hat, 0 = off")
    velocity_filter_hz: float = spec(5.0, gt=0.0, le=1e4)
    force_limit_n: float = spec(12.0, gt=0.0, le=1e4,
                                doc="|fd| clamp: the cylinder delivers about -12..15 N")
    max_stiffness_n_per_m: float = spec(16000.0, gt=0.0, le=1e7,
                                        doc="hard cap on lump stiffness (the guard is the "
                                            "smaller of it and the computed limit); "
                                            "16 N/mm: harder than reported carcinomas")

    def validate(self) -> None:
        ratio = self.control_period_s / self.plant_step_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ParameterError(
                "ControllerParams.plant_step_s: control_period_s must be an integer multiple of"
                f" plant_step_s, got {self.control_period_s!r} / {self.plant_step_s!r}")

    @property
    def substeps(self) -> int:
        return int(round(self.control_period_s / self.plant_step_s))


RENDERING_METHODS = ("paper", "damped", "passivity", "coupling")
"""The lump-rendering laws of the controller tick (``[rendering] method``):

* ``paper``: Eq. (5), fr = R^T diag(Kn, Kt) R dl (Takaiwa 2014), nothing added;
* ``damped``: Eq. (5) plus a contact damper -B_c (n . v_r) n inside a lump: the cylinder's
  own velocity damping (Kv of Eq. 1), which the observer and the viscous compensation
  cancel in free space, kept where the finger touches a lump;
* ``passivity``: Eq. (5) with the time-domain passivity observer and controller
  (Hannaford & Ryu 2002; Ryu, Kim & Hannaford 2004, sampled): the energy that went
  through the port between device and finger while in contact, from the measured force
  the device puts on the finger (generation force minus the compensated inertia and
  damping) and v_r; when it turns negative the device has put out energy, and a
  variable damper -alpha v_r asks for that much back (alpha <= its cap), counted by
  the observer when the force loop delivers it;
* ``coupling``: a virtual coupling (Colgate, Stanley & Brown 1995; Adams & Hannaford
  1999), a spring kc and damper bc between the device and a proxy on which the lump
  acts; the proxy is massless, so it splits the penetration between the lump's spring
  and kc (on the surface for an infinitely stiff lump): fr = Kn kc/(Kn + kc) dl
  - bc Kn/(Kn + kc) (n . v_r) n.
"""


@dataclass(frozen=True, slots=True)
class RenderingParams(Params):
    """How the controller renders a lump (see :data:`RENDERING_METHODS`)."""

    method: str = choice("paper", RENDERING_METHODS,
                         doc="paper | damped | passivity | coupling")
    velocity_filter_hz: float = spec(
        200.0, gt=0.0, le=1e4,
        doc="corner of the contact-velocity estimate v_r the rendering damps with")
    contact_damping_n_s_per_m: float = spec(
        55.0, ge=0.0, le=1e4, doc="damped: B_c, the part of the cylinder's Kv kept in "
                                  "contact (palpsim.analysis.rendering's design rule)")
    coupling_stiffness_n_per_m: float = spec(
        4613.0, gt=0.0, le=1e7, doc="coupling: kc, the spring between device and proxy")
    coupling_damping_n_s_per_m: float = spec(
        55.0, ge=0.0, le=1e4, doc="coupling: bc, the damper between device and proxy")
    passivity_max_damping_n_s_per_m: float = spec(
        300.0, ge=0.0, le=1e5, doc="passivity: the cap of the variable damper alpha")


CONTACT_MODELS = ("rigid", "silicone")
"""How the operator's finger meets the platform (``[breast_model] contact``): ``rigid``
(the finger's mass moves with the platform, the preset, as calibrated) or ``silicone``
(the breast model of the paper's Fig. 1b in series: the fingertip's own mass on the
silicone layer's shear (x, y) and normal (z) stiffness; see docs/breast_model.md)."""


@dataclass(frozen=True, slots=True)
class BreastModelParams(Params):
    """The silicone breast model between finger and platform (assumed values, with
    sources in docs/breast_model.md)."""

    contact: str = choice("rigid", CONTACT_MODELS, doc="rigid | silicone")
    thickness_m: float = spec(0.02, assumed=True, gt=0.0, le=0.2,
                              doc="silicone under the fingertip")
    youngs_modulus_pa: float = spec(
        60e3, assumed=True, gt=0.0, le=1e8,
        doc="platinum-cure silicone of the Ecoflex 00-30 class (100 % modulus 69 kPa)")
    poisson_ratio: float = spec(0.49, assumed=True, ge=0.0, lt=0.5,
                                doc="nearly incompressible elastomer")
    loss_factor: float = spec(0.1, assumed=True, ge=0.0, le=2.0,
                              doc="tan delta of the silicone at the reference frequency")
    loss_reference_hz: float = spec(5.0, assumed=True, gt=0.0, le=1e3,
                                    doc="frequency at which the viscous damper matches "
                                        "the loss factor (the palpation and contact band)")
    preload_force_n: float = spec(2.0, assumed=True, gt=0.0, le=100.0,
                                  doc="the finger's resting normal force on the model")
    fingertip_radius_m: float = spec(0.008, assumed=True, gt=0.0, le=0.05,
                                     doc="radius of the fingertip pad")


@dataclass(frozen=True, slots=True)
class DeviceConfig(Params):
    """A whole configuration: every parameter of the simulated device and controller."""

    n_axes: int = spec(2, integer=True, ge=2, le=3)  # x-y stage, optional z
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    pneumatic: PneumaticParams = field(default_factory=PneumaticParams)
    valve: ValveParams = field(default_factory=ValveParams)
    dac: DacParams = field(default_factory=DacParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    mechanics: MechanicsParams = field(default_factory=MechanicsParams)
    operator: OperatorParams = field(default_factory=OperatorParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    rendering: RenderingParams = field(default_factory=RenderingParams)
    breast_model: BreastModelParams = field(default_factory=BreastModelParams)

    def validate(self) -> None:
        if self.breast_model.contact == "silicone" and self.operator.finger_mass_kg <= 0.0:
            raise ParameterError(
                "breast_model.contact: 'silicone' puts the fingertip's own mass on the "
                "silicone; operator.finger_mass_kg must be > 0, got "
                f"{self.operator.finger_mass_kg!r}")
        if not self.dac.min_voltage_v <= self.valve.neutral_voltage_v <= self.dac.max_voltage_v:
            raise ParameterError(
                f"valve.neutral_voltage_v: {self.valve.neutral_voltage_v!r} must lie within "
                f"the D/A range [{self.dac.min_voltage_v!r}, {self.dac.max_voltage_v!r}]")


def free_platform(config: DeviceConfig) -> DeviceConfig:
    """``config`` with no finger on the simulated platform (operator mass, stiffness and
    damping zero): the rig as commissioning finds it, hands off. Only the simulated
    device reads the operator section; the controller does not."""
    op = config.operator.replace(finger_mass_kg=0.0, finger_stiffness_n_per_m=0.0,
                                 finger_damping_n_s_per_m=0.0)
    # no finger, so nothing rests on the silicone either: the contact is moot
    return config.replace(operator=op, breast_model=config.breast_model.replace(contact="rigid"))


def three_axis(config: DeviceConfig | None = None) -> DeviceConfig:
    """``config`` (default: the paper preset) with the z axis (beyond the paper): a third
    cylinder of the same kind, carried by the x-y platform. The x and y mass compensation
    grows by the z stage's mass; z compensates its own moving mass and weight
    (``controller.z_mass_compensation_kg``). A configuration that already has 3 axes is
    returned as it is."""
    if config is None:
        from .io import preset

        config = preset()
    if config.n_axes == 3:
        return config
    ct = config.controller
    ct = ct.replace(mass_compensation_kg=ct.mass_compensation_kg
                    + config.mechanics.z_stage_mass_kg)
    return config.replace(n_axes=3, controller=ct)


def in_series(config: DeviceConfig | None = None, **breast_model: float) -> DeviceConfig:
    """``config`` (default: the paper preset) with the silicone breast model between
    finger and platform (``breast_model.contact = "silicone"``); keyword arguments
    replace its other values (``thickness_m``, ``youngs_modulus_pa``, ...)."""
    if config is None:
        from .io import preset

        config = preset()
    bm = config.breast_model.replace(contact="silicone", **breast_model)
    return config.replace(breast_model=bm)

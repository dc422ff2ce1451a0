"""ForceController: the discrete controller, run against any Device."""

from __future__ import annotations

import numpy as np

from ..layout import CO_FD, CO_FG, CO_FR, CO_VEL, CO_VOLT, N_CONTROL_OUT, N_CONTROL_STATE
from ..messages import Command, Measurement
from ..params import DeviceConfig, ParameterError
from ..tissue.kernel import empty_tables
from .dob import controller_consts, controller_tick


class ForceController:
    """DOB force control + restriction-force compensation + stiffness rendering.

    The same compiled tick (:func:`palpsim.control.dob.controller_tick`) as the
    simulation kernel. :meth:`step` allocates nothing: it returns the
    controller's own :class:`Command`, overwritten on the next step.

    Parameters
    ----------
    config : configuration (controller, cylinder, D/A sections are used)
    tissue : :class:`palpsim.tissue.Tissue` to render, or None (fr = 0 unless
        a reference is given to :meth:`step`)
    override_stiffness_limit : accept lumps stiffer than the stability guard
        ``controller.max_stiffness_n_per_m`` (at your own risk)
    """

    def __init__(self, config: DeviceConfig, tissue=None,
                 override_stiffness_limit: bool = False) -> None:
        self.config = config
        self.n_axes = config.n_axes
        self._cc = controller_consts(config)[:, None]
        self._cs = np.zeros((self.n_axes, N_CONTROL_STATE, 1))
        self._out = np.zeros((N_CONTROL_OUT, self.n_axes))
        self._tissue_out = np.zeros(3)
        self._zero_ref = np.zeros(self.n_axes)
        self._out[CO_VOLT] = config.valve.neutral_voltage_v
        self._cmd = Command(self._out[CO_VOLT])
        # the command *is* the tick's voltage row (a view): no copy per step
        self._cmd.valve_voltage_v = self._out[CO_VOLT]
        self._safe = Command.safe(self.n_axes, config.valve.neutral_voltage_v)
        self.override_stiffness_limit = override_stiffness_limit
        self.set_tissue(tissue)

    def set_tissue(self, tissue) -> None:
        """Change the rendered tissue (validated against the stability guard)."""
        if tissue is not None:
            tissue.check_stiffness(self.config.controller.max_stiffness_n_per_m,
                                   override=self.override_stiffness_limit)
            tissue.validate_workspace(self.config.cylinder.stroke_m / 2, self.n_axes)
            self._lumps, self._regions = tissue.pack()
        else:
            self._lumps, self._regions = empty_tables()
        self.tissue = tissue

    def reset(self) -> None:
        self._cs[:] = 0.0

    def step(self, meas: Measurement, force_reference_n: np.ndarray | None = None) -> Command:
        """One controller period: measurement in, valve command out."""
        if force_reference_n is None:
            ref = self._zero_ref
        else:
            ref = force_reference_n
            if ref.shape != (self.n_axes,):
                raise ParameterError(f"force_reference_n: expected shape ({self.n_axes},), "
                                     f"got {ref.shape}")
        controller_tick(self._cc, self._cs, 0, meas.data, ref, self._lumps, self._regions,
                        self._tissue_out, self._out)
        return self._cmd

    def safe_command(self) -> Command:
        return self._safe

    @property
    def force_n(self) -> np.ndarray:
        """Generation force computed from the pressure sensors at the last step (N)."""
        return self._out[CO_FG]

    @property
    def force_demand_n(self) -> np.ndarray:
        return self._out[CO_FD]

    @property
    def reference_force_n(self) -> np.ndarray:
        return self._out[CO_FR]

    @property
    def velocity_estimate_m_per_s(self) -> np.ndarray:
        return self._out[CO_VEL]

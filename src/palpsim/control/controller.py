"""ForceController: the discrete controller, run against any Device."""

from __future__ import annotations

import numpy as np

from ..layout import (
    CO_FD,
    CO_FG,
    CO_FR,
    CO_VEL,
    CO_VOLT,
    CS_ENERGY,
    N_CHANNELS,
    N_CONTROL_OUT,
    N_CONTROL_STATE,
)
from ..messages import Command, Measurement
from ..params import DeviceConfig, ParameterError
from ..tissue.kernel import KIND_NONE, L_KIND, empty_tables
from ..tissue.schema import MAX_LUMPS, MAX_SOFT_REGIONS
from .dob import (
    WS_ACTIVE,
    WS_HEADER,
    compiled_prime_at,
    compiled_tick_at,
    controller_consts,
    workspace_size,
)

TISSUE_ROWS = (MAX_LUMPS, MAX_LUMPS * MAX_SOFT_REGIONS)
"""The tissue tables are padded to this many rows (ignored rows cost a type check per
tick), so a new case is written into the workspace in place: a loop that holds
``force_n`` or the command keeps reading the live arrays."""


def _address(a, shape: tuple[int, ...], name: str) -> int:
    """The data address of ``a`` for the compiled tick, after checking what it reads there.

    An array's data never moves while it is referenced (``resize`` refuses unless told
    ``refcheck=False``), and assigning ``shape`` or ``dtype`` keeps its size in bytes:
    the checked size stays.
    """
    if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.shape != shape \
            or not a.flags.c_contiguous or not a.flags.aligned:
        got = (f"{a.dtype} {a.shape}" + ("" if a.flags.c_contiguous else " not C-ordered")
               + ("" if a.flags.aligned else " not aligned")
               if isinstance(a, np.ndarray) else type(a).__name__)
        raise ParameterError(f"{name}: expected an aligned C-ordered float64 array of shape "
                             f"{shape}, "
                             f"got {got}")
    return a.ctypes.data


def _active_rows(lumps: np.ndarray) -> int:
    """Rows up to the last one in use (the kernel visits no padding after it)."""
    used = np.flatnonzero(lumps[:, L_KIND] != KIND_NONE)
    return int(used[-1]) + 1 if used.size else 0


class ForceController:
    """DOB force control + restriction-force compensation + stiffness rendering.

    The same compiled tick (:func:`palpsim.control.dob.controller_tick`) as the
    simulation kernel. :meth:`step` allocates nothing: it returns the
    controller's own :class:`Command`, overwritten on the next step. It hands the
    kernel's compiled entry point (:func:`palpsim.control.dob.compiled_tick_at`) the
    addresses of its arrays (:func:`palpsim.control.dob.controller_tick_at`): a
    measurement or reference array is checked (float64, C-ordered, its shape) the
    first time it is seen and held while it is the current one, so its address stays
    valid.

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
        self._consts = controller_consts(config)
        self._zero_ref = np.zeros(self.n_axes)
        self._zero_ref_at = (self._zero_ref, self._zero_ref.ctypes.data)
        # (array, address) of the current measurement and reference, one attribute each:
        # an address is never paired with an array it does not belong to
        self._meas_at: tuple = (None, 0)
        self._ref_at: tuple = (None, 0)
        self._last_ref_at = self._zero_ref_at  # the reference of the last step, for prime()
        self._tick_at = compiled_tick_at()
        self._prime_at = compiled_prime_at()
        self._cmd = Command(np.full(self.n_axes, config.valve.neutral_voltage_v))
        self._safe = Command.safe(self.n_axes, config.valve.neutral_voltage_v)
        self._ws = None
        self.override_stiffness_limit = override_stiffness_limit
        self.set_tissue(tissue)

    def _pack(self, lumps: np.ndarray, regions: np.ndarray) -> None:
        """One workspace for the compiled tick (``controller_tick_at``): the constants,
        the state (kept across a repack), the outputs and the tissue tables; the
        attributes below are views into it, and the command's voltage is the output row."""
        n, n_cc = self.n_axes, len(self._consts)
        ws = np.zeros(workspace_size(n_cc, n, N_CONTROL_STATE, N_CONTROL_OUT, len(lumps),
                                     len(regions)))
        ws[:6] = (n_cc, n, N_CONTROL_STATE, N_CONTROL_OUT, len(lumps), len(regions))
        views, o = [], WS_HEADER
        for shape in ((n_cc, 1), (n, N_CONTROL_STATE, 1), (3,), (N_CONTROL_OUT, n),
                      lumps.shape, regions.shape):
            size = int(np.prod(shape))
            views.append(ws[o:o + size].reshape(shape))
            o += size
        cc, cs, tout, out, lv, rv = views
        cc[:, 0] = self._consts
        if self._ws is not None:
            cs[:] = self._cs
            out[:] = self._out
        else:
            out[CO_VOLT] = self.config.valve.neutral_voltage_v
        lv[:], rv[:] = lumps, regions
        ws[WS_ACTIVE] = _active_rows(lumps)
        self._ws, self._cc, self._cs, self._tissue_out, self._out = ws, cc, cs, tout, out
        scratch = np.zeros_like(ws)  # prime()'s copy, made here: never in the loop's tick
        self._scratch_at = (scratch, scratch.ctypes.data)
        # one attribute: a step in another thread never pairs an address with a freed array
        self._ws_at = (ws, ws.ctypes.data)
        self._lumps, self._regions = lv, rv
        # the command *is* the tick's voltage row (a view): no copy per step
        self._cmd.valve_voltage_v = out[CO_VOLT]

    def set_tissue(self, tissue) -> None:
        """Change the rendered tissue (validated against the stability guard)."""
        if tissue is not None:
            tissue.check_stiffness(self.config.controller.max_stiffness_n_per_m,
                                   override=self.override_stiffness_limit)
            tissue.validate_workspace(self.config.cylinder.stroke_m / 2, self.n_axes)
            lumps, regions = tissue.pack(*TISSUE_ROWS)
        else:
            lumps, regions = (np.zeros((n, t.shape[1])) for n, t in
                              zip(TISSUE_ROWS, empty_tables()))  # all rows ignored
        if self._ws is not None and lumps.shape == self._lumps.shape \
                and regions.shape == self._regions.shape:
            # in place: the views a running loop holds (force_n, the command) stay valid
            self._lumps[:] = lumps
            self._regions[:] = regions
            self._ws[WS_ACTIVE] = _active_rows(lumps)
        else:  # first call, or a tissue beyond the padded size: a new workspace
            self._pack(lumps, regions)
        self.tissue = tissue

    def set_rendering(self, rendering) -> None:
        """Render lumps with ``rendering`` (:class:`palpsim.params.RenderingParams`) from the
        next step on: the constants are rewritten in the workspace in place (views stay
        valid); call it from the thread that steps the controller, between steps."""
        config = self.config.replace(rendering=rendering)
        self._consts = controller_consts(config)
        self._cc[:, 0] = self._consts
        self._cs[:, CS_ENERGY] = 0.0  # a new method starts with an empty port
        self.config = config

    def reset(self) -> None:
        self._cs[:] = 0.0

    def step(self, meas: Measurement, force_reference_n: np.ndarray | None = None) -> Command:
        """One controller period: measurement in, valve command out."""
        data = meas.data
        held, meas_address = self._meas_at
        if data is not held:
            meas_address = _address(data, (N_CHANNELS, self.n_axes), "meas.data")
            self._meas_at = (data, meas_address)
        if force_reference_n is None:
            ref_at = self._zero_ref_at
        else:
            ref_at = self._ref_at
            if force_reference_n is not ref_at[0]:
                ref_at = (force_reference_n, _address(force_reference_n, (self.n_axes,),
                                                      "force_reference_n"))
                self._ref_at = ref_at
        self._last_ref_at = ref_at  # before the tick: prime() never reads a freed array
        ws, ws_address = self._ws_at  # ws held by this frame for the call
        self._tick_at(ws_address, meas_address, ref_at[1])
        return self._cmd

    def prime(self) -> None:
        """Run the compiled tick once on a scratch copy of the workspace, with the last
        measurement and reference: the controller's state and outputs are unchanged,
        but the code and data the next :meth:`step` uses are back in the caches.

        The 1 kHz loop calls it shortly before each deadline (``FixedRateLoop``'s
        ``prime_lead_s``): while the loop sleeps, the host runs other work on the core
        and evicts the step's code and data (docs/runtime.md, "Priming the
        controller", has the step's p99 with and without). Does nothing before the
        first step.
        """
        data, meas_address = self._meas_at
        if data is None:
            return
        ws, ws_address = self._ws_at
        scratch, scratch_address = self._scratch_at  # the kernel checks it is large enough
        ref, ref_address = self._last_ref_at
        self._prime_at(scratch_address, scratch.size, ws_address, meas_address, ref_address)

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

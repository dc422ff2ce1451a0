"""Wiring: build a device, its controller and its safety supervisor, and hand them on.

As Drake's ``DiagramBuilder`` connects systems that do not know each other,
this module is the one place that names concrete parts: the simulated device
or a hardware backend, :class:`palpsim.control.ForceController` and
:class:`palpsim.device.safety.SafetySupervisor`. The runtime
(:func:`palpsim.runtime.rtcheck.run_system`, :class:`palpsim.runtime.ControlLoop`)
and the trainer receive them; they import no concrete device. The simulated
device, the controller and the supervisor are imported at the top (a missing
one fails loudly at import; there is no stand-in); the serial and NI-DAQmx
backends when asked for, since they need pyserial or the vendor SDK.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .control import ForceController
from .device.contract import Device, DeviceError
from .device.safety import SafetyLimits, SafetySupervisor
from .device.sim import SimDevice
from .params import DeviceConfig, ParameterError, free_platform, preset
from .params.rig import BACKENDS, RigConfig
from .runtime.rtcheck import (
    CPU_LATENCY_US,
    PRIME_LEAD_S,
    SLEEP_SPIN_S,
    check_duration,
    config_for_rate,
    parts_named,
    run_system,
)

__all__ = ["BACKENDS", "System", "backend_system", "build_system", "free_platform",
           "open_device", "rt_check", "run_backend", "sim_system", "STALL_TIMEOUT_S"]



@dataclass(frozen=True)
class System:
    """A wired system: the raw device, its controller and the supervisor around the device."""

    config: DeviceConfig
    device: Device
    controller: ForceController
    supervisor: SafetySupervisor

    def names(self) -> dict[str, str | None]:
        return parts_named(self.device, self.controller, self.supervisor)


def build_system(config: DeviceConfig, device: Device, *,
                 max_missed_ticks: int | None = None, tissue: Any = None) -> System:
    """Wire ``device`` with a ForceController and a SafetySupervisor for ``config``.

    ``max_missed_ticks`` overrides the supervisor's watchdog (ticks without a
    command); ``tissue`` is rendered by the controller.
    """
    kw = {} if max_missed_ticks is None else {"max_missed_ticks": int(max_missed_ticks)}
    supervisor = SafetySupervisor(device, SafetyLimits.from_config(config, **kw))
    return System(config, device, ForceController(config, tissue=tissue), supervisor)


def sim_system(config: DeviceConfig, *, watchdog_s: float | None = None,
               tissue: Any = None) -> System:
    """The simulated device wired as a rig would be (rendering ``tissue``).

    ``watchdog_s`` relaxes the supervisor's watchdog for hosts where a tick may
    stall (the trainer shares a small machine with a browser): the simulated
    plant only advances when written to, so a stalled tick harms nothing.
    Hardware keeps the strict default.
    """
    n = None
    if watchdog_s is not None:
        n = max(10, int(round(watchdog_s / config.controller.control_period_s)))
    return build_system(config, SimDevice(config), max_missed_ticks=n, tissue=tissue)


def open_device(backend: str, config: DeviceConfig, port: str | None = None, *,
                rig: RigConfig | None = None, reply_timeout_s: float | None = None) -> Device:
    """The raw Device for ``--backend``: ``sim``, ``serial`` or ``nidaq``.

    ``rig`` (the rig file, :mod:`palpsim.params.rig`) gives the serial port and
    timeouts, the NI-DAQmx channel map and scales, and the homing offsets;
    ``port`` and ``reply_timeout_s`` (the command line) override the file.
    """
    rig = rig if rig is not None else RigConfig()
    offsets = list(rig.homing.position_offset_m)  # the device checks one per axis
    if backend == "sim":
        return SimDevice(config)
    if backend == "serial":
        port = port or rig.serial.port
        if not port:
            raise ParameterError("--port: the serial backend needs a port (a device path, "
                                 "a pty from 'palpsim virtual-rig --pty', or socket://HOST:PORT;"
                                 " or [serial] port in the --rig file)")
        from .device.serial_backend import SerialDevice  # pyserial is imported with it
        timeout = reply_timeout_s if reply_timeout_s is not None else rig.serial.reply_timeout_s
        try:
            return SerialDevice(port, config, baudrate=rig.serial.baudrate, timeout_s=timeout,
                                hello_timeout_s=rig.serial.hello_timeout_s,
                                position_offset_m=offsets)
        except DeviceError as exc:
            raise ParameterError(str(exc)) from None
    if backend == "nidaq":
        from .device.nidaq_backend import NidaqDevice  # the vendor SDK is imported lazily
        try:
            return NidaqDevice(config, rig.nidaq, position_offset_m=offsets)
        except DeviceError as exc:
            raise ParameterError(str(exc)) from None
    raise ParameterError(f"--backend: unknown backend {backend!r} ({', '.join(BACKENDS)})")


def backend_system(backend: str, config: DeviceConfig, *, port: str | None = None,
                   rig: RigConfig | None = None, reply_timeout_s: float | None = None,
                   tissue: Any = None, max_missed_ticks: int | None = None) -> System:
    """``open_device`` wired with the controller (rendering ``tissue``) and the supervisor."""
    dev = open_device(backend, config, port, rig=rig, reply_timeout_s=reply_timeout_s)
    return build_system(config, dev, tissue=tissue, max_missed_ticks=max_missed_ticks)


def rt_check(rate_hz: float, duration_s: float, config: DeviceConfig | None = None, *,
             realtime: bool = True, record: str | Path | None = None,
             tissue: Any = None, spin_s: float = SLEEP_SPIN_S,
             cpu_latency_us: int | None = CPU_LATENCY_US,
             prime_lead_s: float | None = PRIME_LEAD_S) -> dict:
    """Run the control loop at ``rate_hz`` for ``duration_s`` and report its timing.

    The real controller against the simulated device, the safety supervisor
    and the state bus in between, exactly as ``palpsim run --backend sim``
    does, rendering ``tissue`` (checked by the caller) with the configuration's
    rendering method; the control period is replaced by ``1 / rate_hz``. See
    :func:`palpsim.runtime.rtcheck.run_system` for the keys returned.
    """
    check_duration(duration_s)
    cfg = config_for_rate(config if config is not None else preset(), rate_hz)
    s = sim_system(cfg, tissue=tissue)
    return run_system(cfg, s.device, s.controller, s.supervisor, duration_s, record,
                      realtime=realtime, max_lateness_s=None, handle_signals=True,
                      spin_s=spin_s, cpu_latency_us=cpu_latency_us,
                      prime_lead_s=prime_lead_s)


STALL_TIMEOUT_S = 1.0
"""A run against a backend ends in the safe state when no tick finished for this long
(a device call that blocks; see ``ControlLoop(stall_timeout_s=...)``)."""


def run_backend(backend: str, duration_s: float, config: DeviceConfig | None = None, *,
                port: str | None = None, record: str | Path | None = None,
                realtime: bool = True, stall_timeout_s: float | None = STALL_TIMEOUT_S,
                on_stall=None, rig: RigConfig | None = None, tissue: Any = None,
                reply_timeout_s: float | None = None, spin_s: float = SLEEP_SPIN_S,
                cpu_latency_us: int | None = CPU_LATENCY_US,
                prime_lead_s: float | None = PRIME_LEAD_S) -> dict:
    """The real-time loop (real controller, supervisor) against a backend; returns the summary.

    Faults (device errors, watchdog, supervisor, a stalled device) end the run in the
    safe state and are reported in the summary's ``fault``; the recording is closed.
    ``on_stall(message)`` is called from the stall watchdog's thread after the safe
    command was written (the CLI ends the process there). ``tissue`` is rendered (the
    caller has checked it against the stiffness guard).
    """
    cfg = config if config is not None else preset()
    s = backend_system(backend, cfg, port=port, rig=rig, reply_timeout_s=reply_timeout_s,
                       tissue=tissue)
    out = run_system(cfg, s.device, s.controller, s.supervisor, duration_s, record,
                     realtime=realtime, handle_signals=True, stall_timeout_s=stall_timeout_s,
                     on_stall=on_stall, spin_s=spin_s, cpu_latency_us=cpu_latency_us,
                     prime_lead_s=prime_lead_s)
    out["backend"] = backend
    return out

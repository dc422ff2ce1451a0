"""A stand-in for nidaqmx-python and one multifunction card, for the NI-DAQmx backend's tests.

``install(monkeypatch)`` puts a module tree ``nidaqmx``, ``nidaqmx.constants``,
``nidaqmx.errors`` and ``nidaqmx.system`` into ``sys.modules`` and returns the
:class:`FakeCard` behind it. The card records every call (``card.calls``) and
lets a test set what the card "sees": ``card.voltages[phys] = V`` on the
analog inputs, ``card.encoder_ticks[ctr] = counts`` on the counters (X4
quadrature counts since the counter task started); ``card.outputs[phys]`` is
the last voltage each analog output generated.

Names and signatures are those of nidaqmx-python (``Task(new_task_name="")``,
``ai_channels.add_ai_voltage_chan(physical_channel, name_to_assign_to_channel="",
terminal_config=..., min_val=-5.0, max_val=5.0, ...)``,
``timing.cfg_samp_clk_timing(rate, source="", active_edge=Edge.RISING,
sample_mode=AcquisitionType.FINITE, samps_per_chan=1000)``, ``read()``,
``write(data, auto_start=..., timeout=10.0)``, ``DaqError(message, error_code,
task_name="")``). The rules it enforces, each raising ``DaqError``:

* a physical channel must exist on a known device (``Dev1``: ai0-31, ao0-3,
  ctr0-3) and be of the kind the ``add_*_chan`` call creates (-200170;
  unknown device -200220);
* channels are added and timing configured only before the task starts
  (-200479, "cannot be performed while the task is running");
* a task holds one kind of channel, and a counter-input task one counter;
* enum arguments must be members of the right enum (the real API calls
  ``.value`` on them); ranges must satisfy min < max within +-10 V;
* a physical channel in use by another running task is reserved (-50103,
  the driver's "resource is reserved"); reservation is taken at start and
  released at stop and close;
* ``read``/``write`` of a hardware-timed single-point task that was never
  started is an error (the fake is stricter than the driver here, which may
  auto-start); an on-demand task that is not running is committed, started
  and stopped around the call, as the driver does, and each such implicit
  start is counted (``card.implicit_starts``): that is the per-tick cost the
  backend must not pay. An on-demand write with ``auto_start=False`` to a
  task that is not running is refused (nothing would be generated);
* ``read()`` of a task with k channels returns a list of k floats, a single
  float when k == 1 (one sample per channel, as nidaqmx does); a write
  carries exactly one finite sample per channel within the channel's range;
* starting a running task, and any call on a closed task (-200088), fail.

Error codes are the driver's where we know them (-50103, -200170, -200220,
-200479, -200088); the others are placeholders of the fake.
"""

from __future__ import annotations

import enum
import math
import re
import sys
import types
from collections.abc import Sequence
from dataclasses import dataclass, field

# -- constants (the members the backend and the tests use, with the driver's values) ----


class TerminalConfiguration(enum.Enum):
    DEFAULT = -1
    RSE = 10083
    NRSE = 10078
    DIFF = 10106
    PSEUDO_DIFF = 12529


class AcquisitionType(enum.Enum):
    FINITE = 10178
    CONTINUOUS = 10123
    HW_TIMED_SINGLE_POINT = 12522


class EncoderType(enum.Enum):
    X_1 = 10090
    X_2 = 10091
    X_4 = 10092
    TWO_PULSE_COUNTING = 15903


class EncoderZIndexPhase(enum.Enum):
    AHIGH_BHIGH = 10040
    AHIGH_BLOW = 10041
    ALOW_BHIGH = 10042
    ALOW_BLOW = 10043


class Edge(enum.Enum):
    RISING = 10280
    FALLING = 10171


class VoltageUnits(enum.Enum):
    VOLTS = 10348
    FROM_CUSTOM_SCALE = 10065


class LengthUnits(enum.Enum):
    METERS = 10219
    INCHES = 10379
    TICKS = 10304
    FROM_CUSTOM_SCALE = 10065


READ_ALL_AVAILABLE = -1
_NUM_SAMPLES_UNSET = -2147483648  # nidaqmx.task.NUM_SAMPLES_UNSET
_AUTO_START_UNSET = object()      # nidaqmx.task.AUTO_START_UNSET

# -- errors ------------------------------------------------------------------------

RESOURCE_RESERVED = -50103
PHYS_CHAN_DOES_NOT_EXIST = -200170
INVALID_DEVICE_ID = -200220
TASK_RUNNING = -200479
INVALID_TASK = -200088
FAKE_RULE = -209999  # placeholder for the fake's other rules


class Error(Exception):
    """Base of nidaqmx's errors (``nidaqmx.errors.Error``)."""


class DaqError(Error):
    """``nidaqmx.errors.DaqError``: message, NI-DAQmx error code, task name."""

    def __init__(self, message: str, error_code: int, task_name: str = "") -> None:
        if task_name:
            message = f"{message}\n\nTask Name: {task_name}"
        super().__init__(message)
        self._error_code = int(error_code)

    @property
    def error_code(self) -> int:
        return self._error_code


# -- the card --------------------------------------------------------------------


@dataclass
class FakeCard:
    """What the card sees and generates, and the log of every call made to the API."""

    devices: dict[str, dict[str, int]] = field(
        default_factory=lambda: {"Dev1": {"ai": 32, "ao": 4, "ctr": 4}})
    voltages: dict[str, float] = field(default_factory=dict)
    encoder_ticks: dict[str, int] = field(default_factory=dict)
    outputs: dict[str, float] = field(default_factory=dict)
    calls: list[tuple[str, str, dict]] = field(default_factory=list)
    tasks: list[FakeTask] = field(default_factory=list)
    implicit_starts: int = 0
    reserved: dict[str, str] = field(default_factory=dict)  # physical channel -> task name
    _failures: list[tuple[str, str | None, Exception]] = field(default_factory=list)

    def count(self, method: str, task: FakeTask | None = None) -> int:
        """How many calls of ``method`` (on ``task``, or on any task)."""
        return sum(1 for t, m, _ in self.calls
                   if m == method and (task is None or t == task.name))

    def fail_next(self, method: str, channel: str | None = None,
                  error: Exception | None = None) -> None:
        """Make the next ``method`` call (on a task holding ``channel``) raise ``error``."""
        self._failures.append((method, channel, error or DaqError(
            f"injected failure of {method}", FAKE_RULE)))

    def task_of(self, physical_channel: str) -> FakeTask:
        """The (last created) task holding ``physical_channel``."""
        key = _norm(physical_channel)
        for t in reversed(self.tasks):
            if key in (_norm(c.physical_channel) for c in t._channels):
                return t
        raise KeyError(physical_channel)

    # used by the fake tasks
    def _log(self, task: FakeTask, method: str, **kw) -> None:
        self.calls.append((task.name, method, kw))
        named = {_norm(c) for c in _expand(kw.get("physical_channel", ""))}
        for i, (m, ch, exc) in enumerate(self._failures):
            if m == method and (ch is None or _norm(ch) in task._physical() | named):
                del self._failures[i]
                raise exc

    def _check_channel(self, phys: str, kind: str) -> None:
        dev, _, name = _norm(phys).partition("/")
        known = {d.lower(): d for d in self.devices}
        if dev not in known:
            raise DaqError(f"Device identifier is invalid: {phys!r}", INVALID_DEVICE_ID)
        m = re.fullmatch(r"([a-z]+)(\d+)", name)
        n = self.devices[known[dev]].get(kind, 0)
        if m is None or m.group(1) != kind or int(m.group(2)) >= n:
            raise DaqError(f"Physical channel specified does not exist on this device: "
                           f"{phys!r} (a {kind} channel was asked for)", PHYS_CHAN_DOES_NOT_EXIST)


def _norm(phys: str) -> str:
    return phys.strip().strip("/").lower()


def _expand(physical_channel: str) -> list[str]:
    """``Dev1/ai0:2, Dev1/ai5`` -> four channel names, as nidaqmx's channel strings."""
    out = []
    for part in physical_channel.split(","):
        part = part.strip()
        m = re.fullmatch(r"(.*?)(\d+):(\d+)", part)
        if m:
            lo, hi = int(m.group(2)), int(m.group(3))
            step = 1 if hi >= lo else -1
            out += [f"{m.group(1)}{i}" for i in range(lo, hi + step, step)]
        elif part:
            out.append(part)
    return out


def _need_enum(value, enum_type: type[enum.Enum], arg: str) -> None:
    if not isinstance(value, enum_type):
        # the real API calls value.value and fails with an AttributeError
        raise AttributeError(f"{arg}: expected a {enum_type.__name__} member, got {value!r}")


def _check_range(min_val: float, max_val: float, task: FakeTask) -> None:
    if not (-10.0 <= min_val < max_val <= 10.0):
        raise DaqError(f"Requested range [{min_val}, {max_val}] V is not supported "
                       "(min < max within +-10 V)", FAKE_RULE, task.name)


# -- channels and tasks --------------------------------------------------------------


@dataclass
class FakeChannel:
    kind: str  # "ai", "ao" or "ci"
    physical_channel: str
    min_val: float = -10.0
    max_val: float = 10.0
    settings: dict = field(default_factory=dict)


class _Collection:
    def __init__(self, task: FakeTask) -> None:
        self._task = task

    def __len__(self) -> int:
        return sum(1 for c in self._task._channels if c.kind == self._kind)

    def _add(self, physical_channel: str, method: str, **settings) -> list[FakeChannel]:
        t = self._task
        t._usable()
        t._card._log(t, method, physical_channel=physical_channel, **settings)
        if t._running:
            raise DaqError("Specified operation cannot be performed while the task is "
                           f"running ({method})", TASK_RUNNING, t.name)
        if any(c.kind != self._kind for c in t._channels):
            raise DaqError(f"A task holds one kind of channel: cannot add {self._kind} to a "
                           f"{t._channels[0].kind} task", FAKE_RULE, t.name)
        names = _expand(physical_channel)
        for ch in names:
            t._card._check_channel(ch, self._phys_kind)
        if self._kind == "ci" and len(t._channels) + len(names) > 1:
            raise DaqError("A counter input task can contain only one counter channel",
                           FAKE_RULE, t.name)
        added = [FakeChannel(self._kind, ch, settings.get("min_val", -10.0),
                             settings.get("max_val", 10.0), settings) for ch in names]
        t._channels += added
        return added


class _AIChannels(_Collection):
    _kind = _phys_kind = "ai"

    def add_ai_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            terminal_config=TerminalConfiguration.DEFAULT, min_val=-5.0,
                            max_val=5.0, units=VoltageUnits.VOLTS, custom_scale_name=""):
        _need_enum(terminal_config, TerminalConfiguration, "terminal_config")
        _need_enum(units, VoltageUnits, "units")
        _check_range(min_val, max_val, self._task)
        return self._add(physical_channel, "add_ai_voltage_chan",
                         terminal_config=terminal_config, min_val=min_val, max_val=max_val)


class _AOChannels(_Collection):
    _kind = _phys_kind = "ao"

    def add_ao_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            min_val=-10.0, max_val=10.0, units=VoltageUnits.VOLTS,
                            custom_scale_name=""):
        _need_enum(units, VoltageUnits, "units")
        _check_range(min_val, max_val, self._task)
        return self._add(physical_channel, "add_ao_voltage_chan", min_val=min_val,
                         max_val=max_val)


class _CIChannels(_Collection):
    _kind, _phys_kind = "ci", "ctr"

    def add_ci_lin_encoder_chan(self, counter, name_to_assign_to_channel="",
                                decoding_type=EncoderType.X_4, zidx_enable=False, zidx_val=0,
                                zidx_phase=EncoderZIndexPhase.AHIGH_BHIGH,
                                units=LengthUnits.METERS, dist_per_pulse=0.001,
                                initial_pos=0.0, custom_scale_name=""):
        _need_enum(decoding_type, EncoderType, "decoding_type")
        _need_enum(zidx_phase, EncoderZIndexPhase, "zidx_phase")
        _need_enum(units, LengthUnits, "units")
        if not dist_per_pulse > 0:
            raise DaqError(f"dist_per_pulse must be > 0, got {dist_per_pulse}", FAKE_RULE,
                           self._task.name)
        return self._add(counter, "add_ci_lin_encoder_chan", decoding_type=decoding_type,
                         units=units, dist_per_pulse=float(dist_per_pulse),
                         initial_pos=float(initial_pos))


class _Timing:
    def __init__(self, task: FakeTask) -> None:
        self._task = task
        self.samp_clk_rate = 0.0
        self.samp_clk_src = ""
        self.samp_quant_samp_mode: AcquisitionType | None = None  # None: on demand

    def cfg_samp_clk_timing(self, rate, source="", active_edge=Edge.RISING,
                            sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
        t = self._task
        t._usable()
        t._card._log(t, "cfg_samp_clk_timing", rate=rate, source=source,
                     active_edge=active_edge, sample_mode=sample_mode)
        _need_enum(active_edge, Edge, "active_edge")
        _need_enum(sample_mode, AcquisitionType, "sample_mode")
        if t._running:
            raise DaqError("Specified operation cannot be performed while the task is "
                           "running (cfg_samp_clk_timing)", TASK_RUNNING, t.name)
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise DaqError(f"Sample clock rate must be > 0, got {rate!r}", FAKE_RULE, t.name)
        self.samp_clk_rate, self.samp_clk_src = float(rate), source
        self.samp_quant_samp_mode = sample_mode


class FakeTask:
    """``nidaqmx.Task`` on the fake card."""

    _card: FakeCard  # set on the class made by ``install``

    def __init__(self, new_task_name: str = "") -> None:
        card = self._card
        if not new_task_name:
            new_task_name = f"_unnamedTask<{sum(1 for t in card.tasks if t._auto_name)}>"
            self._auto_name = True
        else:
            self._auto_name = False
        self.name = new_task_name
        self._channels: list[FakeChannel] = []
        self._running = False
        self._closed = False
        self.ai_channels = _AIChannels(self)
        self.ao_channels = _AOChannels(self)
        self.ci_channels = _CIChannels(self)
        self.timing = _Timing(self)
        card.tasks.append(self)
        card.calls.append((self.name, "Task", {}))

    # nidaqmx.Task is a context manager
    def __enter__(self) -> FakeTask:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def channel_names(self) -> list[str]:
        return [c.physical_channel for c in self._channels]

    @property
    def is_running(self) -> bool:
        """The fake's view (not a nidaqmx property)."""
        return self._running

    @property
    def is_closed(self) -> bool:
        """The fake's view (not a nidaqmx property)."""
        return self._closed

    def _physical(self) -> set[str]:
        return {_norm(c.physical_channel) for c in self._channels}

    def _usable(self) -> None:
        if self._closed:
            raise DaqError("Task specified is invalid or does not exist (closed)", INVALID_TASK,
                           self.name)

    @property
    def _hwtsp(self) -> bool:
        return self.timing.samp_quant_samp_mode is AcquisitionType.HW_TIMED_SINGLE_POINT

    def _reserve(self) -> None:
        if not self._channels:
            raise DaqError("Task contains no channels: add a channel before starting",
                           FAKE_RULE, self.name)
        card = self._card
        for ch in self._physical():
            owner = card.reserved.get(ch)
            if owner is not None and owner != self.name:
                raise DaqError(f"The specified resource is reserved: {ch} is in use by task "
                               f"{owner!r}", RESOURCE_RESERVED, self.name)
        for ch in self._physical():
            card.reserved[ch] = self.name

    def _release(self) -> None:
        card = self._card
        for ch in self._physical():
            if card.reserved.get(ch) == self.name:
                del card.reserved[ch]

    def start(self) -> None:
        self._usable()
        self._card._log(self, "start")
        if self._running:
            raise DaqError("The task is already running", FAKE_RULE, self.name)
        self._reserve()
        self._running = True
        for c in self._channels:
            if c.kind == "ci":
                self._card.encoder_ticks.setdefault(c.physical_channel, 0)

    def stop(self) -> None:
        self._usable()
        self._card._log(self, "stop")
        if self._running:
            self._running = False
            self._release()

    def close(self) -> None:
        self._card.calls.append((self.name, "close", {}))
        if self._closed:
            return  # nidaqmx warns (DaqResourceWarning) and returns
        self._running = False
        self._release()
        self._closed = True

    def _around(self, what: str, auto_start) -> bool:
        """Check a read/write may run; True when it needs an implicit start/stop."""
        if self._running:
            return False
        if self._hwtsp:
            raise DaqError(f"{what} of a hardware-timed single-point task that was never "
                           "started: start the task first", FAKE_RULE, self.name)
        if auto_start is False:
            raise DaqError(f"{what} with auto_start=False to a task that is not running: "
                           "nothing would be generated", FAKE_RULE, self.name)
        return True

    def read(self, number_of_samples_per_channel=_NUM_SAMPLES_UNSET, timeout=10.0):
        self._usable()
        self._card._log(self, "read", number_of_samples_per_channel=number_of_samples_per_channel)
        if number_of_samples_per_channel not in (_NUM_SAMPLES_UNSET, 1):
            raise DaqError("the fake reads one sample per channel", FAKE_RULE, self.name)
        if any(c.kind == "ao" for c in self._channels):
            raise DaqError("Cannot read from an output task", FAKE_RULE, self.name)
        implicit = self._around("read", None)
        if implicit:
            self._reserve()
        values = [self._sample(c) for c in self._channels]
        if implicit:
            self._release()
            self._card.implicit_starts += 1
        if not values:
            raise DaqError("Task contains no channels", FAKE_RULE, self.name)
        return values[0] if len(values) == 1 else values

    def _sample(self, c: FakeChannel) -> float:
        card = self._card
        if c.kind == "ai":  # the ADC saturates at the channel's range
            v = float(card.voltages.get(c.physical_channel, 0.0))
            return min(max(v, c.min_val), c.max_val)
        ticks = int(card.encoder_ticks.get(c.physical_channel, 0))
        return c.settings["initial_pos"] + ticks * c.settings["dist_per_pulse"]

    def write(self, data, auto_start=_AUTO_START_UNSET, timeout=10.0):
        self._usable()
        self._card._log(self, "write", data=data, auto_start=auto_start)
        chans = [c for c in self._channels if c.kind == "ao"]
        if not chans or len(chans) != len(self._channels):
            raise DaqError("Write needs an analog output task", FAKE_RULE, self.name)
        values = self._one_sample(data, len(chans))
        for c, v in zip(chans, values, strict=True):
            if not (math.isfinite(v) and c.min_val <= v <= c.max_val):
                raise DaqError(f"Attempted writing analog data that is too large or too "
                               f"small, or not finite: {v!r} on {c.physical_channel} "
                               f"(range [{c.min_val}, {c.max_val}])", FAKE_RULE, self.name)
        implicit = self._around("write", None if auto_start is _AUTO_START_UNSET
                                else auto_start)
        if implicit:
            self._reserve()
        for c, v in zip(chans, values, strict=True):
            self._card.outputs[c.physical_channel] = v
        if implicit:
            self._release()
            self._card.implicit_starts += 1
        return 1

    def _one_sample(self, data, k: int) -> list[float]:
        def num(x) -> float:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise DaqError(f"Write data must be numbers, got {x!r}", FAKE_RULE, self.name)
            return float(x)

        if k == 1:  # a scalar, or a list of samples of that one channel
            items = list(data) if isinstance(data, Sequence) else [data]
        else:       # one value per channel (a list of lists would be several samples)
            items = list(data) if isinstance(data, Sequence) else None
        if items is None or len(items) != k:
            raise DaqError(f"Write of one sample per channel to {k} channel(s) got {data!r}",
                           FAKE_RULE, self.name)
        return [num(x) for x in items]

    def wait_for_next_sample_clock(self, timeout=10.0):
        self._usable()
        self._card._log(self, "wait_for_next_sample_clock", timeout=timeout)
        if not (self._running and self._hwtsp):
            raise DaqError("wait_for_next_sample_clock needs a running hardware-timed "
                           "single-point task", FAKE_RULE, self.name)
        return False  # not late


# -- nidaqmx.system --------------------------------------------------------------------


@dataclass
class _Device:
    name: str


class _System:
    def __init__(self, card: FakeCard) -> None:
        self._card = card

    @property
    def devices(self) -> list[_Device]:
        return [_Device(n) for n in self._card.devices]


# -- install -------------------------------------------------------------------------


def install(monkeypatch, card: FakeCard | None = None) -> FakeCard:
    """Put the fake ``nidaqmx`` module tree into ``sys.modules``; the card behind it."""
    card = card if card is not None else FakeCard()
    task_cls = type("Task", (FakeTask,), {"_card": card})

    root = types.ModuleType("nidaqmx")
    root.__path__ = []  # a package, so that ``from nidaqmx.constants import ...`` resolves
    constants = types.ModuleType("nidaqmx.constants")
    for obj in (TerminalConfiguration, AcquisitionType, EncoderType, EncoderZIndexPhase, Edge,
                VoltageUnits, LengthUnits):
        setattr(constants, obj.__name__, obj)
    constants.READ_ALL_AVAILABLE = READ_ALL_AVAILABLE
    errors = types.ModuleType("nidaqmx.errors")
    errors.Error, errors.DaqError = Error, DaqError
    system = types.ModuleType("nidaqmx.system")
    system.System = types.SimpleNamespace(local=lambda: _System(card))
    root.Task, root.DaqError = task_cls, DaqError
    root.constants, root.errors, root.system = constants, errors, system
    for name, mod in (("nidaqmx", root), ("nidaqmx.constants", constants),
                      ("nidaqmx.errors", errors), ("nidaqmx.system", system)):
        monkeypatch.setitem(sys.modules, name, mod)
    return card

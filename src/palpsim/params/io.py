"""TOML load/save of whole configurations; unknown keys are errors."""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from ._base import ParameterError, Params, short_repr
from .schema import check_keys
from .sets import DeviceConfig

PRESET_DIR = Path(__file__).with_name("presets")


def from_dict(cls: type, data: dict[str, Any], where: str = "") -> Any:
    """Build parameter dataclass ``cls`` from a (nested) mapping, strictly."""
    if not isinstance(data, dict):
        raise ParameterError(f"{where or cls.__name__}: expected a table, got "
                             f"{short_repr(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    check_keys(data, fields, where)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        f = fields[key]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING \
            else f.default
        if isinstance(default, Params):
            kwargs[key] = from_dict(type(default), value, path)
        elif "choices" in f.metadata:
            kwargs[key] = value  # a string of a fixed set, checked by the class
        else:
            if isinstance(value, (dict, list, str, bool)):
                raise ParameterError(f"{path}: expected a number, got {type(value).__name__} "
                                     f"{short_repr(value)}")
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        # Field errors are prefixed with the class name; show the TOML path instead.
        # (Cross-section checks already name the path below this table: keep it.)
        head, _, rest = str(exc).partition(":")
        name = head[len(cls.__name__) + 1:] if head.startswith(cls.__name__ + ".") else head
        prefix = f"{where}." if where else ""
        raise ParameterError(f"{prefix}{name}:{rest}") from None


MAX_TOML_BYTES = 1 << 20
"""Largest TOML file palpsim reads (1 MiB): a configuration, case or scenario is a few
kB; a larger file is a mistake, and parsing it would take seconds."""


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """Parse TOML text; invalid or absurdly nested text is a one-line ParameterError."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{where}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ParameterError(f"{where}: nested too deeply to be a palpsim file") from None


def read_toml(path: str | Path, what: str = "configuration") -> dict[str, Any]:
    """Parse a TOML file; unreadable or invalid files become one-line ParameterErrors.

    Only regular files up to :data:`MAX_TOML_BYTES` are read (a FIFO would block,
    a device or a huge file is not a palpsim file).
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise ParameterError(f"{p}: cannot read {what} ({exc.strerror})") from None
    import stat

    if not stat.S_ISREG(st.st_mode):
        raise ParameterError(f"{p}: cannot read {what} (not a regular file)")
    if st.st_size > MAX_TOML_BYTES:
        raise ParameterError(f"{p}: {st.st_size} bytes, more than a {what} can be "
                             f"({MAX_TOML_BYTES} bytes)")
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParameterError(f"{p}: cannot read {what} ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{p}: not a UTF-8 text file (byte {exc.start}), so not TOML") \
            from None
    return parse_toml(text, str(p))


def loads_config(text: str, what: str = "configuration") -> DeviceConfig:
    """A configuration from TOML text (a recording's ``config_toml``), strictly."""
    return from_dict(DeviceConfig, parse_toml(text, what))


def load_config(path: str | Path) -> DeviceConfig:
    """Read a whole configuration from TOML; missing keys take preset defaults."""
    return from_dict(DeviceConfig, read_toml(path, "configuration"))


@functools.lru_cache(maxsize=64)
def dumps_config(cfg: DeviceConfig) -> str:
    """The configuration as TOML text (cached: every recording stores it)."""
    return tomli_w.dumps(cfg.to_dict())


def save_config(cfg: DeviceConfig, path: str | Path) -> None:
    Path(path).write_text(dumps_config(cfg))


def preset(name: str = "takaiwa2014") -> DeviceConfig:
    """A named preset shipped with palpsim (``takaiwa2014`` is the default device)."""
    f = PRESET_DIR / f"{name}.toml"
    if not f.exists():
        known = ", ".join(sorted(p.stem for p in PRESET_DIR.glob("*.toml")))
        raise ParameterError(f"preset: unknown preset {name!r} (known: {known})")
    return load_config(f)

"""Compiling the kernels ahead of a command (palpsim.simulate.compile): a cold cache
compiles in processes of its own with a bar, a warm one compiles and prints nothing, a
failure names its task, and the CLI compiles what the command runs, never for a
configuration it will refuse."""

from __future__ import annotations

import io
import os

import pytest

from palpsim.cli import _compile_kernels, build_parser
from palpsim.simulate import compile as kernels


@pytest.fixture
def empty_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    return tmp_path / "numba"


@pytest.mark.slow  # a real cold compile of the controller's step (about 10 s)
def test_a_cold_cache_compiles_in_a_process_with_a_bar_and_a_warm_one_does_nothing(
        empty_cache):
    assert kernels.missing(["controller_step"]) == ["controller_step"]
    bar = io.StringIO()
    assert kernels.ensure_compiled(["controller_step"], stream=bar) == ["controller_step"]
    text = bar.getvalue().lstrip("\r")
    assert text.startswith(kernels.DESCRIPTION + ": 0 of 1") and "1 of 1" in text
    assert (empty_cache / "compiled-controller_step.stamp").is_file()
    assert any(p.suffix == ".nbi" for p in empty_cache.rglob("*"))  # numba's own index
    again = io.StringIO()
    assert kernels.ensure_compiled(["controller_step"], stream=again) == []
    assert again.getvalue() == "" and kernels.missing(["controller_step"]) == []


def test_a_failing_compile_names_its_task(empty_cache):
    c = kernels.Compilation(["no_such_task"], 1, io.StringIO())
    with pytest.raises(RuntimeError, match="(?s)no_such_task.*exit 1.*unknown compile task"):
        c.wait()


def test_unknown_tasks_are_refused_and_the_disabled_compiler_compiles_nothing(
        empty_cache, monkeypatch):
    with pytest.raises(ValueError, match="unknown compile task"):
        kernels.missing(["nope"])
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "1")
    assert kernels.start(kernels.ALL) is None


def _asked(argv, monkeypatch) -> list:
    asked = []
    monkeypatch.setattr(kernels, "missing", lambda tasks: list(tasks))
    monkeypatch.setattr(kernels, "jit_disabled", lambda: False)
    monkeypatch.setattr(kernels, "ensure_compiled", lambda tasks: asked.append(tuple(tasks)))
    _compile_kernels(build_parser().parse_args(argv))
    return asked


def test_the_cli_compiles_what_the_command_runs(monkeypatch, tmp_path):
    assert _asked(["reproduce", "--out", str(tmp_path)], monkeypatch) == [kernels.CLOSED_LOOP]
    assert _asked(["simulate"], monkeypatch) == [kernels.RIGID]
    assert _asked(["rt-check"], monkeypatch) == [kernels.RUNTIME]
    assert _asked(["history", "--db", str(tmp_path / "h.db")], monkeypatch) == []
    sil = tmp_path / "sil.toml"
    sil.write_text('[breast_model]\ncontact = "silicone"\n')
    (got,) = _asked(["simulate", "--config", str(sil)], monkeypatch)
    assert set(kernels.CLOSED_LOOP) <= set(got)


def test_a_configuration_the_command_refuses_compiles_nothing(monkeypatch, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors]\nseed = -1e308\n")
    assert _asked(["simulate", "--config", str(bad)], monkeypatch) == []
    assert _asked(["simulate", "--config", str(tmp_path / "missing.toml")], monkeypatch) == []


def test_the_stamps_live_in_numbas_cache_folder(empty_cache):
    assert kernels.cache_dir() == empty_cache
    assert os.environ["NUMBA_CACHE_DIR"] == str(empty_cache)

"""Small specs for the study tests (quick force step: ~0.1 s per chunk once compiled)."""

import textwrap

import pytest


def spec_text(chunk_size: int = 2, steps: int = 3, extra: str = "") -> str:
    return textwrap.dedent(f"""\
        [sweep]
        base = "takaiwa2014"
        evaluation = "force_step"
        quick = true
        metrics = ["time_to_63_s", "overshoot_pct"]
        sampling = "grid"
        chunk_size = {chunk_size}
        {extra}

        [[parameter]]
        key = "mechanics.moving_mass_kg"
        low = 0.08
        high = 0.16
        steps = {steps}

        [[parameter]]
        key = "mechanics.viscous_damping_n_s_per_m"
        values = [5.0, 15.0]
        """)


@pytest.fixture
def write_spec(tmp_path):
    def write(text: str, name: str = "spec.toml"):
        p = tmp_path / name
        p.write_text(text)
        return p
    return write

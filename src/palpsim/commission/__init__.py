"""Commissioning a rig: from a bare rig to a configuration the trainer can use.

``palpsim commission`` runs these steps against a backend (``serial`` or
``nidaq``; the tests use ``palpsim virtual-rig``), each through the same
real-time loop, safety supervisor and recorder that ``run`` and ``serve`` use:

1. ``sensors``  valves at neutral, then a small pulse per axis: offsets and noise
   of every channel, sign conventions (a positive command raises fg and x), the
   accelerometer's axis and sign (against the encoder's second derivative);
2. ``homing``   a low-force, speed-limited push to both ends of every axis; the
   mid-stroke origin becomes the rig file's ``[homing]`` offset;
3. ``identify`` an open-loop chirp around the valve null per axis
   (:class:`palpsim.control.Excitation`, amplitude-limited) on the free
   platform, fitted by :func:`palpsim.analysis.identify.identify`;
4. ``analyze``  the identified model's force loop and stiffness limit, and the
   recommended controller values (:func:`palpsim.analysis.summary.recommend`);
5. ``check``    the closed loop with the new configuration: a force step against a
   virtual wall at half the stiffness guard, judged by the one stability
   detector (:func:`palpsim.experiments.detector.recording_stable`).

Every step can be run alone and re-run; results accumulate in
``OUT/commission.json``, and ``OUT/report.md``, ``OUT/rig.toml`` (the rig file)
and ``OUT/config.toml`` (the identified configuration with the recommended
controller values) are rewritten after each step.
"""

from .steps import STEPS, Commissioning, run_steps

__all__ = ["STEPS", "Commissioning", "run_steps"]

"""palpsim.experiments: the paper's five experiments as pure ``run(scenario) -> Result``.

One module each (``force_step``, ``force_sine``, ``disturbance``, ``stiffness``,
``lump_trace`` incl. the collapse case), metric functions in ``metrics``, and
the name -> scenario table in ``registry``. See docs/experiments.md.
"""

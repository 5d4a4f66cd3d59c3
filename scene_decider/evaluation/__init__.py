"""Evaluation of lane-change agents: the fixed-seed protocol, metrics, parallel runner, Ray experiments, reports.

- :mod:`.protocol`   traffic levels, a-priori fixed scenario seeds, episode length
- :mod:`.metrics`    per-episode metrics from per-decision records
- :mod:`.runner`     agents x scenarios in parallel worker processes -> tidy results table
- :mod:`.results`    results table + manifest format
- :mod:`.cli`        ``scene-decider evaluate``
- :mod:`.experiment` ``scene-decider experiment`` (architectures x seeds x hyperparameters on Ray Tune)
- :mod:`.report`     ``scene-decider report`` (docs/results.md, figures, Welch t-tests)
"""

"""Online estimation, ``pdr stream``: readings in as they come, estimates out as they are ready.

:mod:`~pdr.stream.estimator` (the estimators' interface), :mod:`~pdr.stream.sources` (a walk
played back, a CSV file maybe still being written, stdin), :mod:`~pdr.stream.stance` (labels and
the detectors, causally), :mod:`~pdr.stream.writer` (``head.csv``, ``trajectory.csv``,
``report.json``), :mod:`~pdr.stream.driver` (the stream). numpy only: torch comes in with the
fixed-lag smoother (:mod:`pdr.smooth.fixed_lag`).
"""

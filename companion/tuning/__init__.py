"""Gain tuning (Optuna) and Monte-Carlo campaigns (Dask) over a set of conditions.

* :mod:`.targets`: what is flown: a study scenario or an app mission (in-process, as fast
  as the machine allows), with profile values set by dotted key; the metrics of one run.
* :mod:`.space`: the search space file (ranges, log scale) over dotted profile keys.
* :mod:`.conditions`: the conditions file (seeds, and dotted-key values per condition).
* :mod:`.tune`: ``companion tune``; :mod:`.campaign`: ``companion campaign``.
* :mod:`.report`: tables and figures of both; :mod:`.cli`: the command-line wiring.

Optuna and Dask are an optional extra (``pip install -e '.[tune]'``); nothing outside this
package imports them.
"""

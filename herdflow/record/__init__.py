"""Rerun recordings of rollouts (docs/recordings.md): traces collected while a batch runs, written
as one ``.rrd`` per batch with a default blueprint. See :mod:`herdflow.record.rrd` for the
entity layout and :mod:`herdflow.record.trace` for how steps are sampled.

Kept light on purpose: the command line imports :mod:`herdflow.record.viewer` and
:mod:`herdflow.record.output` for every command, so the names below (which bring numba through
the simulator's state) load lazily, on first use.
"""

from __future__ import annotations

from herdflow.lazy import lazy_names

_LAZY = {
    "RecordParams": "herdflow.record.rrd",
    "episode_path": "herdflow.record.rrd",
    "make_blueprint": "herdflow.record.rrd",
    "write_recording": "herdflow.record.rrd",
    "EpisodeTrace": "herdflow.record.trace",
    "TraceCollector": "herdflow.record.trace",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_names(__name__, _LAZY)

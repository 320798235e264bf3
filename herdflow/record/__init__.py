"""Rerun recordings of rollouts (docs/recordings.md): traces collected while a batch runs, written
as one ``.rrd`` per batch with a default blueprint. See :mod:`herdflow.record.rrd` for the
entity layout and :mod:`herdflow.record.trace` for how steps are sampled."""

from herdflow.record.rrd import RecordParams, episode_path, make_blueprint, write_recording
from herdflow.record.trace import EpisodeTrace, TraceCollector

__all__ = ["EpisodeTrace", "RecordParams", "TraceCollector", "episode_path", "make_blueprint", "write_recording"]

"""The one-process anomaly map's state as JSON: what ``gateway serve`` saves every few minutes so that
a restart loads it and replays only the reports stored since, not every report ever stored.

Pure: an :class:`~gateway.clustering.arsca.Arsca` in, a JSON-able dict out, and back.  The clusters
keep their ids, the lazy-decay days, the counters and everything ARSCA's rules read (the PostgreSQL
map's row format, :func:`gateway.clustering.pgmap._to_json`).  A state saved under another
configuration, or by another version of this format, is refused with the reason, and the caller
rebuilds from the store instead.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time

from gateway.clustering.arsca import Arsca, ArscaConfig, ArscaStats
from gateway.link.periodic import PeriodicRefresh

log = logging.getLogger(__name__)

VERSION = 1


class CheckpointError(ValueError):
    """A saved state that cannot be restored (the message says why)."""


def _config_dict(cfg: ArscaConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def arsca_state(a: Arsca) -> dict:
    """Everything of ``a`` a restore needs (per-road thresholds are not kept: ``gateway serve`` has none)."""
    from gateway.clustering.pgmap import _to_json
    if a.thresholds is not None:
        raise CheckpointError("a map with per-road thresholds cannot be checkpointed")
    return {"version": VERSION, "config": _config_dict(a.cfg), "day": a.day, "next": a._next,
            "ref_lat": a._ref_lat, "stats": dataclasses.asdict(a.stats), "touched": sorted(a._touched),
            "clusters": {str(cid): json.loads(_to_json(c)) for cid, c in a.clusters.items()}}


def restore_arsca(state: dict, cfg: ArscaConfig) -> Arsca:
    """The map ``state`` describes, under ``cfg`` (which must be the one it was saved under)."""
    from gateway.clustering.pgmap import _from_json
    if not isinstance(state, dict) or state.get("version") != VERSION:
        raise CheckpointError(f"checkpoint version {state.get('version') if isinstance(state, dict) else None!r}, "
                              f"this code reads {VERSION}")
    if state.get("config") != _config_dict(cfg):
        raise CheckpointError("the checkpoint was saved under another ARSCA configuration")
    try:
        a = Arsca(cfg, ref_lat=state["ref_lat"])
        if state["ref_lat"] is not None:
            a._init_frame(state["ref_lat"])
        a.day, a._next = state["day"], int(state["next"])
        a.stats = ArscaStats(**state["stats"])
        a._touched = set(int(x) for x in state["touched"])
        for key, d in state["clusters"].items():
            c = _from_json(int(key), d)
            c.cell = a._cell(c.v[0], c.v[1])
            a.clusters[c.cid] = c
            a._grid.setdefault(c.cell, set()).add(c.cid)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint: {exc!r}") from None
    return a


class CheckpointWriter(PeriodicRefresh):
    """Save ``service.checkpoint()`` into ``store`` every ``period_s``, in a thread of its own (the
    state is taken under the service's lock, written outside it)."""

    thread_name = "map-checkpoint"

    def __init__(self, service, store, period_s: float = 300.0) -> None:
        super().__init__(period_s)
        self.service, self.store = service, store

    def _refresh(self, now: float) -> None:
        state = self.service.checkpoint()
        self.store.save_checkpoint(state, now)
        log.info("map checkpoint saved: %d clusters", len(state["arsca"]["clusters"]))

    def save_now(self) -> None:
        """Save at once (after a repair); a failure is logged, and the next period tries again."""
        try:
            self.refresh(time.time())
        except Exception as exc:    # noqa: BLE001 - the repair stands in memory; the next save keeps it
            self.failures += 1
            log.warning("map checkpoint after a change failed (%s); the next one in %.0f s", exc, self.refresh_s)

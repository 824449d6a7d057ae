"""The Ray engine: many drives corrected in parallel with Ray Data, one model per actor.

Each drive is one row of a Ray dataset; ``map_batches`` with a callable class and an
``ActorPoolStrategy`` starts ``num_actors`` actors, each of which loads the map and the
weights once (the same :class:`~service.batch.correct.DriveCorrector` the local engine
uses) and corrects whole drives, writing their files itself. Ray is an optional extra
(``pip install -e '.[ray]'`` in the repository); importing this module does not import it.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from service.batch.errors import BatchError
from service.batch.jobs import DriveJob

log = logging.getLogger(__name__)


class _CorrectActor:
    """One Ray actor: one model and one map, many drives."""

    def __init__(
        self, map_path: str, weights: str | None, threshold: float | None, batch_size: int
    ):
        import os

        from service.batch.correct import DriveCorrector

        os.environ["LANENAV_MODEL_THREADS"] = (
            "1"  # one core per actor (num_cpus=1); load_predictor reads it
        )
        self.corrector = DriveCorrector.from_paths(
            map_path, weights, threshold=threshold, batch_size=batch_size
        )

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        from service.batch.jobs import run_job

        results: dict[str, list[Any]] = {"track": [], "ok": [], "error": [], "summary": []}
        fields = list(DriveJob.__dataclass_fields__)
        for i in range(len(batch["track"])):
            kw = {}
            for f in fields:
                v = batch[f][i]
                kw[f] = None if v is None or (isinstance(v, str) and v == "") else v
            kw["video_offset_s"] = float(kw["video_offset_s"] or 0.0)
            job = DriveJob(**kw)
            results["track"].append(job.track)
            try:
                s = run_job(self.corrector, job)
                results["ok"].append(True)
                results["error"].append("")
                results["summary"].append(json.dumps(s))
            except BatchError as e:  # a bad drive must not take the others down
                results["ok"].append(False)
                results["error"].append(str(e))
                results["summary"].append("")
        return {k: np.array(v, dtype=object) for k, v in results.items()}


def run_ray(
    jobs: Sequence[DriveJob],
    *,
    map_path: str,
    weights: str | None = None,
    threshold: float | None = None,
    num_actors: int = 2,
    batch_size: int = 16,
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Correct ``jobs`` on Ray; returns one dict per drive (the summary, or ``error``).

    Connects to ``address`` (e.g. ``"auto"`` for a running cluster) or starts a local
    Ray with ``num_actors`` CPUs when none is running.
    """
    try:
        import ray
        import ray.data
    except ImportError as e:
        raise BatchError(
            "--engine ray needs Ray: pip install -e '.[ray]' (from the repository root)"
        ) from e
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_actors, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        rows = []
        for j in jobs:
            d = asdict(j)
            rows.append({k: ("" if v is None else v) for k, v in d.items()})
        ds = ray.data.from_items(rows, override_num_blocks=len(rows))
        out = ds.map_batches(
            _CorrectActor,
            fn_constructor_kwargs={
                "map_path": str(map_path),
                "weights": None if weights is None else str(weights),
                "threshold": threshold,
                "batch_size": batch_size,
            },
            batch_size=1,
            compute=ray.data.ActorPoolStrategy(size=num_actors),
            num_cpus=1,
        ).take_all()
    finally:
        if started:
            ray.shutdown()
    results = []
    for r in out:
        if r["ok"]:
            results.append(json.loads(r["summary"]))
        else:
            results.append({"track": r["track"], "error": r["error"]})
    order = {j.track: i for i, j in enumerate(jobs)}
    return sorted(results, key=lambda s: order.get(s.get("track", ""), 0))

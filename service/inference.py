"""The model inside the service: one way to load it, one thread to run it.

:func:`load_predictor` is the only place that loads the predictor (the HTTP app,
``lanenav serve``, batch correction and its Ray actors, ``predict``, ``eval-real``, the
benchmarks): weights, backend, threshold and threads all come from
:class:`~service.settings.Settings`. The commands that work on the torch network itself
(evaluation, calibration, export, the model benchmark) load it with :func:`load_network`
(or draw an untrained one with :func:`random_network`).

Why one long-lived inference thread per process (``InferencePool``), on which the model
is also loaded and warmed up: torch runs its CPU kernels on OpenMP (libgomp). libgomp
gives *every* thread that starts a parallel region its own team of worker threads, and
``torch.set_num_threads`` sets the team size of the calling thread only (plus a default
that other threads pick up lazily). libgomp also counts the threads of all teams: while
there are no more than there are cores, a thread waiting at a barrier spins up to
300 000 times before it sleeps; once there are more, only 100 times
(``gomp_throttled_spin_count_var``), so between the ~100 parallel regions of one forward
pass the threads sleep on a futex and must be woken. Loading the model on the main thread
(a team) and running it on an executor thread (a second team) crosses that line on a
small machine: the same predictor ran about twice as slowly in a ``ThreadPoolExecutor``
thread as on the main thread, with any ``set_num_threads``. Hence: one thread owns the
model for the process's whole life, sets its thread count once, and is the only thread
that ever runs torch; more throughput comes from more processes
(``lanenav serve --workers N``), each with ``cores / N`` model threads. The default
backend, ONNX Runtime, has its own thread pool, and its preprocessing is numpy
(``model.preprocess.to_input_array``), so the ONNX path never enters OpenMP at all.

Back-pressure: one inference runs at a time and at most ``queue_size`` wait; beyond that
a request is answered 503 with ``Retry-After`` at once. Each admitted request has a
deadline (from admission, queue wait included); past it the answer is 503
``deadline_exceeded`` (the client's remedy is the same as for overload).
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from service.errors import DeadlineExceeded, Overloaded
from service.settings import Settings

log = logging.getLogger(__name__)
T = TypeVar("T")


def set_model_threads(threads: int) -> None:
    """The calling thread's torch (OpenMP) team size; call it on the thread that runs the
    model. ONNX Runtime's count is fixed when its session is built (:func:`load_predictor`).
    """
    import torch

    torch.set_num_threads(threads)


def settings_from_flags(**flags: Any) -> Settings:
    """Settings from the environment with the command-line values that were given (not
    None) on top. A bad value is a ``ValueError`` naming the setting, in one line."""
    from pydantic import ValidationError

    try:
        return Settings(**{k: v for k, v in flags.items() if v is not None})
    except ValidationError as e:
        first = e.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "lane model"
        raise ValueError(f"bad setting {field}: {first['msg']}") from None


def load_predictor(settings: Settings) -> Any:
    """The predictor the settings describe (``weights_path``, ``backend``, ``threshold``).

    Its threads are ``settings.threads_per_process()``: ONNX Runtime's intra-op pool
    (spinning between runs or not: ``settings.model_spinning``), and
    torch's team of the *calling* thread, so call this on the thread that will run the
    model (the service does it on its inference thread).
    Raises ``model.ModelError`` (missing or broken weights) and ``ValueError``.
    """
    from model import EgoLanePredictor

    threads = settings.threads_per_process()
    set_model_threads(threads)
    return EgoLanePredictor.from_pretrained(
        settings.weights_path,
        backend=settings.backend,
        threshold=settings.threshold,
        intra_op_threads=threads,
        onnx_spinning=settings.model_spinning,
    )


def load_network(weights: str | os.PathLike | None = None) -> tuple[Any, Any, dict[str, Any]]:
    """``(EgoLaneNet, ModelConfig, meta)`` of a checkpoint .pt, ``None`` the shipped
    ``model/weights/default.pt``: for the commands that need the torch module itself
    (``eval``, ``calibrate``, ``export``, ``bench model``). Everything that predicts goes
    through :func:`load_predictor`. Raises ``model.ModelError`` (missing or broken file).
    """
    from pathlib import Path

    from model.checkpoint import load_checkpoint
    from model.errors import WeightsNotFoundError
    from model.predictor import DEFAULT_WEIGHTS

    path = DEFAULT_WEIGHTS if weights is None else Path(weights)
    if not path.is_file():  # the predictor's words, so every command says the same
        raise WeightsNotFoundError(f"no weights file at {path}")
    return load_checkpoint(path)


def random_network(size: str, seed: int = 0) -> tuple[Any, Any, dict[str, Any]]:
    """``(EgoLaneNet, ModelConfig, meta)`` of an untrained network of ``size`` (``lite``
    or ``paper``), its weights drawn from torch seed ``seed``: for timing and tests only.
    """
    import torch

    from model import EgoLaneNet, ModelConfig

    if size not in ("lite", "paper"):
        raise ValueError(f"unknown network size {size!r}; expected lite or paper")
    torch.manual_seed(seed)
    cfg = ModelConfig.lite() if size == "lite" else ModelConfig.paper()
    meta = {"name": f"random-init-{size}", "version": "0", "random_init": True}
    return EgoLaneNet(cfg).eval(), cfg, meta


def warm_up(predictor: Any, runs: int = 2) -> None:
    """A few predictions on a blank frame: first-call costs (kernel selection, the
    runtime's memory arena) are paid at start-up, not by the first client."""
    import numpy as np

    cfg = predictor.config
    frame = np.zeros((cfg.input_height, cfg.input_width, 3), np.uint8)
    for _ in range(runs):
        predictor.predict(frame)


class InferencePool:
    """The process's one inference thread, with a bounded queue and deadlines.

    ``threads``: torch threads, set once on the inference thread when it starts.
    ``call`` runs a function there and waits (start-up: loading, warm-up); ``run`` is the
    request path (admission, deadline; never blocks the event loop).
    """

    def __init__(self, queue_size: int, retry_after_s: int, threads: int | None = None) -> None:
        self.capacity = 1 + queue_size
        self.retry_after_s = retry_after_s
        self._executor = ThreadPoolExecutor(
            1,
            thread_name_prefix="lanenav-infer",
            initializer=set_model_threads if threads else None,
            initargs=(threads,) if threads else (),
        )
        self._lock = threading.Lock()
        self._in_flight = 0

    @property
    def in_flight(self) -> int:
        """Requests running or waiting."""
        return self._in_flight

    def call(self, fn: Callable[..., T], *args: Any, **kw: Any) -> T:
        """``fn(*args, **kw)`` on the inference thread, waiting for it (start-up only)."""
        return self._executor.submit(fn, *args, **kw).result()

    def _release(self, _fut: object) -> None:
        with self._lock:
            self._in_flight -= 1

    async def run(self, fn: Callable[..., T], *args: Any, timeout_s: float, **kw: Any) -> T:
        """``fn(*args, **kw)`` on the inference thread; raises Overloaded / DeadlineExceeded."""
        retry = {"Retry-After": str(self.retry_after_s)}
        with self._lock:
            if self._in_flight >= self.capacity:
                raise Overloaded(
                    "the inference thread is busy and the queue is full", headers=retry
                )
            self._in_flight += 1
        try:
            fut = self._executor.submit(fn, *args, **kw)
        except BaseException:
            self._release(None)
            raise
        # The slot is freed when the work really ends, not when the client stops waiting:
        # a timed-out inference still occupies the thread.
        fut.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s)
        except TimeoutError:
            fut.cancel()  # drops it if still queued
            raise DeadlineExceeded(
                f"request not finished within {timeout_s:g} s", headers=retry
            ) from None

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)

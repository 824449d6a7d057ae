"""ONNX export of :class:`EgoLaneNet` and the ONNX Runtime inference backend.

The exported graph takes ``image`` float32 ``(B, 3, H, W)`` RGB in [0, 1] (dynamic batch
axis ``B``) and returns ``evidence (B, 2, M)``, ``vp (B, 2)``, ``horizon (B, 2)`` and ``features (B, C)``
(the pooled backbone features the domain check measures) exactly as ``EgoLaneNet.forward`` (ImageNet normalisation is inside the graph). The model config
and metadata ride along as ONNX ``metadata_props`` (``lanenav.config``,
``lanenav.meta``, JSON) so an ``.onnx`` file is self-describing.
"""

from __future__ import annotations

import io
import json
import logging
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.config import ModelConfig
from model.errors import CheckpointError, WeightsNotFoundError
from model.network import EgoLaneNet

log = logging.getLogger(__name__)

DEFAULT_OPSET = 17
INPUT_NAME = "image"
OUTPUT_NAMES = ("evidence", "vp", "horizon", "features")


class _ExportWrapper(torch.nn.Module):
    """Drops the attention output (None) so the graph has four fixed outputs."""

    def __init__(self, net: EgoLaneNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, x: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net(x)
        return out.evidence, out.vp, out.horizon, out.features


def export_onnx_bytes(
    net: EgoLaneNet, meta: dict[str, Any] | None = None, opset: int = DEFAULT_OPSET
) -> bytes:
    """Serialise ``net`` (eval mode) to an ONNX model; returns the model bytes."""
    import onnx

    if opset < 17:
        raise ValueError(f"opset must be >= 17, got {opset}")
    cfg = net.cfg
    was_training = net.training
    net.eval()
    x = torch.rand(1, 3, cfg.input_height, cfg.input_width)
    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            # The TorchScript exporter is deprecated in favour of the dynamo one, which
            # needs onnxscript (not a dependency); it still produces a correct graph.
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", UserWarning)
            torch.onnx.export(
                _ExportWrapper(net),
                (x,),
                buf,
                input_names=[INPUT_NAME],
                output_names=list(OUTPUT_NAMES),
                dynamic_axes={INPUT_NAME: {0: "batch"}, **{n: {0: "batch"} for n in OUTPUT_NAMES}},
                opset_version=opset,
                dynamo=False,
                do_constant_folding=True,
            )
    finally:
        net.train(was_training)
    proto = onnx.load_from_string(buf.getvalue())
    props = {"lanenav.config": json.dumps(cfg.to_dict()), "lanenav.meta": json.dumps(meta or {})}
    for key, value in props.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    return proto.SerializeToString()


def export_onnx(
    net: EgoLaneNet,
    path: str | os.PathLike,
    meta: dict[str, Any] | None = None,
    opset: int = DEFAULT_OPSET,
) -> Path:
    """Write ``net`` as an ONNX file (see :func:`export_onnx_bytes`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(export_onnx_bytes(net, meta, opset))
    return path


class OnnxBackend:
    """ONNX Runtime (CPU) session for an exported EgoLaneNet.

    ``model``: ONNX bytes or a path. ``intra_op_threads``: ORT's intra-op thread count
    (None = ORT's default, all cores). ``spinning``: whether ORT's pool threads busy-wait
    for work after a run instead of sleeping (ORT's ``session.intra_op.allow_spinning``
    and ``session.inter_op.allow_spinning``; ORT's default is to spin). Spinning saves the
    wake-up of each thread on an idle machine; on shared cores the spinning thread takes
    the core the caller and the other jobs need (docs/BENCHMARKS.md, "Session 4").
    """

    def __init__(
        self,
        model: bytes | str | os.PathLike,
        intra_op_threads: int | None = None,
        spinning: bool = True,
    ):
        import onnxruntime as ort

        if not isinstance(model, bytes):
            path = Path(model)
            if not path.is_file():
                raise WeightsNotFoundError(f"no ONNX model at {path}")
            model = path.read_bytes()
        #: the serialized model (``lanenav serve --workers N`` writes it once for all)
        self.model_bytes = model
        opts = ort.SessionOptions()
        if intra_op_threads is not None:
            opts.intra_op_num_threads = int(intra_op_threads)
        opts.inter_op_num_threads = 1
        for pool in ("intra_op", "inter_op"):
            opts.add_session_config_entry(
                f"session.{pool}.allow_spinning", "1" if spinning else "0"
            )
        #: whether the pool threads spin between runs (as asked; see above)
        self.spinning = bool(spinning)
        try:
            self.session = ort.InferenceSession(
                model, sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # ORT raises its own Fail/InvalidGraph types
            raise CheckpointError(f"not a loadable ONNX model: {str(e)[:200]}") from e
        props = self.session.get_modelmeta().custom_metadata_map
        if "lanenav.config" not in props:
            raise CheckpointError("ONNX model has no lanenav.config metadata (not ours?)")
        try:
            self.config = ModelConfig.from_dict(json.loads(props["lanenav.config"]))
            self.meta: dict[str, Any] = json.loads(props.get("lanenav.meta", "{}"))
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"ONNX model has an incompatible config: {e}") from e

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``x`` float32 ``(B, 3, H, W)`` RGB [0, 1] -> ``(evidence, vp, horizon,
        features)``."""
        outs = self.session.run(
            list(OUTPUT_NAMES), {INPUT_NAME: np.ascontiguousarray(x, dtype=np.float32)}
        )
        return outs[0], outs[1], outs[2], outs[3]

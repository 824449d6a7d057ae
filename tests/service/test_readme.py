"""The README's shell blocks, run as a user pastes them: twice in a row, in bash with
errors fatal, against a real ``lanenav serve`` process with the shipped model and the
bundled demo map (what ``make serve`` runs).

The only change to the text is the port: the server listens on a free one instead of
8000, so that the test never meets a server someone left running.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import stop_server, wait_ready

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
SHIPPED_WEIGHTS = ROOT / "model" / "weights" / "default.pt"


def shell_blocks(section: str) -> list[str]:
    """The ```bash blocks of one ``## section`` of the README, in order."""
    text = README.read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(section)}\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert m, f"README has no section '## {section}'"
    return re.findall(r"^```bash\n(.*?)^```", m.group(1), re.M | re.S)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _clean_env() -> dict[str, str]:
    """The caller's environment without LANENAV_* (a fresh shell has none)."""
    return {k: v for k, v in os.environ.items() if not k.startswith("LANENAV_")}


def _venv_dir(tmp_path: Path) -> Path:
    """A working directory whose ``.venv`` is the environment running the tests, so that
    the README's ``source .venv/bin/activate`` works and its outputs land in tmp_path."""
    if sys.prefix == sys.base_prefix or not (Path(sys.prefix) / "bin" / "activate").is_file():
        pytest.skip("the tests do not run in a virtual environment (make test makes one)")
    (tmp_path / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    return tmp_path


def _run_block(block: str, cwd: Path, timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "-e", "-o", "pipefail", "-c", block],
        cwd=cwd,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


@pytest.fixture(scope="module")
def demo_server():
    """``lanenav serve`` with its defaults (shipped model, demo map) on a free port."""
    if not SHIPPED_WEIGHTS.is_file():
        pytest.skip("no shipped model at model/weights/default.pt")
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--workers", "1"],
        cwd=ROOT,
        env=_clean_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        wait_ready(proc, base, within_s=60)
        yield base
    finally:
        stop_server(proc, 15)


def test_readme__quick_start_runs_twice_as_pasted(demo_server, tmp_path):
    blocks = shell_blocks("Quick start")
    assert len(blocks) == 1, "the quick start is one block to paste"
    block = blocks[0]
    assert "http://127.0.0.1:8000/localize" in block
    block = block.replace("http://127.0.0.1:8000", demo_server)
    cwd = _venv_dir(tmp_path)
    for attempt in (1, 2):
        t0 = time.monotonic()
        r = _run_block(block, cwd, timeout_s=90)
        assert r.returncode == 0, f"run {attempt} failed:\n{r.stdout}\n{r.stderr}"
        first = json.loads((cwd / "demo" / "answer1.json").read_text())
        second = json.loads((cwd / "demo" / "answer2.json").read_text())
        # the fix lies on a street of the demo map: matched and snapped
        assert first["position"] is not None and first["lane"]["lane_count"] >= 1
        assert first["track"] and second["position"] is not None
        # the second request carried the first answer's token, and it was accepted
        assert not [w for w in second["warnings"] if w.startswith("track token ignored")]
        # the multipart-free request of the same frame and fix: the same lane and position
        third = json.loads((cwd / "demo" / "answer3.json").read_text())
        assert (third["lane"], third["position"]) == (first["lane"], first["position"])
        # what the terminal shows: the pretty-printed answers
        assert r.stdout.count('"lane": {') == 3
        assert time.monotonic() - t0 < 60
    # the interactive API page the README points to
    page = httpx.get(f"{demo_server}/docs", timeout=10)
    assert page.status_code == 200 and "swagger" in page.text.lower()


@pytest.mark.slow
def test_readme__offline_correction_runs_twice_as_pasted(tmp_path):
    if not SHIPPED_WEIGHTS.is_file():
        pytest.skip("no shipped model at model/weights/default.pt")
    (block,) = shell_blocks("Correct a recorded drive offline")
    cwd = _venv_dir(tmp_path)
    for attempt in (1, 2):
        r = _run_block(block, cwd, timeout_s=600)
        assert r.returncode == 0, f"run {attempt} failed:\n{r.stdout}\n{r.stderr}"
        assert "offline HMM" in r.stdout
        assert (cwd / "demo" / "drive" / "corrected.csv").is_file()
        assert (cwd / "demo" / "drive" / "corrected.geojson").is_file()


@pytest.mark.slow
def test_readme__fleet_adaptation_runs_twice_as_pasted(tmp_path):
    """The fleet section runs from the repository root (configs/finetune.toml warm-starts
    from model/weights/default.pt): the working directory gets both as links."""
    if not SHIPPED_WEIGHTS.is_file():
        pytest.skip("no shipped model at model/weights/default.pt")
    (block,) = shell_blocks("Adapt the model to your fleet")
    cwd = _venv_dir(tmp_path)
    (cwd / "configs").symlink_to(ROOT / "configs", target_is_directory=True)
    (cwd / "model").mkdir()
    (cwd / "model" / "weights").symlink_to(ROOT / "model" / "weights", target_is_directory=True)
    for attempt in (1, 2):
        r = _run_block(block, cwd, timeout_s=900)
        assert r.returncode == 0, f"run {attempt} failed:\n{r.stdout}\n{r.stderr}"
        assert re.search(r"^kept [1-9]\d* of \d+ fixes", r.stdout, re.M), r.stdout
        meta = torch_meta(cwd / "demo" / "fleet" / "adapted.pt")
        assert meta["adapted_on"]["frames"] > 0
        assert (cwd / "demo" / "fleet" / "finetune" / "best.pt.calibration.json").is_file()
        assert (cwd / "demo" / "fleet" / "drive2" / "corrected.csv").is_file()


def torch_meta(path: Path) -> dict:
    from model.checkpoint import read_checkpoint

    return read_checkpoint(path)["meta"]

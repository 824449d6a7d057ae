"""Run the ``lanenav`` command line in a child process under a memory and a time cap.

For the reliability tests: an input that makes the command allocate without bound or run
without end must fail the test (the child is killed: ``MemoryError`` under the address
space cap, ``subprocess.TimeoutExpired`` past the time cap), never the machine.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: Address space of the child, bytes: the command with torch and ONNX Runtime loaded
#: needs about 1.5 GiB of it; a lane model array the length of a time gap needs far more.
DEFAULT_MEMORY_BYTES = 3 * 2**30


def run_cli(
    args: list[str], *, timeout_s: float = 120.0, memory_bytes: int = DEFAULT_MEMORY_BYTES
) -> subprocess.CompletedProcess[str]:
    """``lanenav ARGS`` in a child capped at ``memory_bytes`` of address space and
    ``timeout_s`` of wall time (``subprocess.TimeoutExpired`` past it)."""

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    code = "import sys; from service.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        preexec_fn=cap,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        cwd=ROOT,
    )


def assert_clean_refusal(result: subprocess.CompletedProcess[str], message: str) -> None:
    """Exit 2, one line on stderr containing ``message``, no traceback."""
    err = result.stderr.strip()
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    assert result.returncode == 2, (result.returncode, result.stdout[-500:], err[-1000:])
    lines = [line for line in err.splitlines() if not line.startswith(("INFO", "WARNING"))]
    assert len(lines) == 1 and message in lines[0], err[-1000:]

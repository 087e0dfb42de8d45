"""One run of ``posegrasp bench pick``: ``python -m tools.cli up --config <trial TOML> --quiet`` in
its own session, its JSON summary (the last stdout line), and a clean stop of every process it
started, also when the bench is interrupted. Units: wall s."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["KILL_MARGIN_S", "parse_summary", "run_interruptible", "run_trial", "stop_run"]

ROOT = Path(__file__).resolve().parents[2]

#: extra wall seconds the bench waits beyond ``up --timeout-s`` (start-up, clean stop) before killing
KILL_MARGIN_S = 45.0
STDERR_TAIL_CHARS = 4000


def parse_summary(stdout: str) -> dict | None:
    """The last stdout line that is a JSON object with a "result" (``up`` prints it last)."""
    for line in reversed(stdout.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                d = json.loads(line)
            except ValueError:
                continue
            if isinstance(d, dict) and "result" in d:
                return d
    return None


def _descendants(pid: int) -> list[int]:
    """Pids of all descendants of ``pid`` (Linux /proc; the launcher's nodes run in own sessions)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _signal(pid: int, sig: int, group: bool) -> None:
    try:
        os.killpg(pid, sig) if group else os.kill(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_run(proc: subprocess.Popen, grace_s: float = 25.0) -> None:
    """SIGINT the ``up`` process group (it stops its nodes cleanly), then SIGKILL what is left."""
    kids = _descendants(proc.pid)
    if proc.poll() is None:
        _signal(proc.pid, signal.SIGINT, True)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            _signal(proc.pid, signal.SIGKILL, True)
            proc.wait(10)
    for pid in kids:  # nodes in their own sessions that outlived the launcher
        _signal(pid, signal.SIGKILL, True)
        _signal(pid, signal.SIGKILL, False)


def run_trial(config: Path, timeout_s: float) -> dict:
    """One ``posegrasp up`` run: its summary, or a synthetic "error"/"timeout" summary."""
    cmd = [sys.executable, "-m", "tools.cli", "up", "--config", str(config), "--quiet"]
    cmd += ["--timeout-s", f"{timeout_s:g}", "--run-dir", str(config.with_suffix(".run"))]
    t0, pipe, killed = time.monotonic(), subprocess.PIPE, False
    kw = {"stdin": subprocess.DEVNULL, "stdout": pipe, "stderr": pipe, "start_new_session": True}
    proc = subprocess.Popen(cmd, cwd=ROOT, text=True, **kw)
    try:
        out, err = proc.communicate(timeout=timeout_s + KILL_MARGIN_S)
    except subprocess.TimeoutExpired:
        killed = True
        stop_run(proc)
        out, err = proc.communicate()
    except BaseException:  # Ctrl-C / SIGTERM of the bench: never leave the nodes behind
        stop_run(proc)
        raise
    wall = round(time.monotonic() - t0, 2)
    summary = parse_summary(out)
    if summary is None or killed:
        why = f"bench killed the run after {wall:.0f} s" if killed else "no JSON summary from `up`"
        synthetic = {"result": "timeout" if killed else "error", "reason": f"{why} (exit {proc.returncode})"}
        synthetic.update(attempts=0, duration_s=wall, stderr_tail=err[-STDERR_TAIL_CHARS:])
        summary = {**synthetic, "up_summary": summary} if summary is not None else synthetic
    return {"summary": summary, "exit_code": proc.returncode, "wall_s": wall}


def run_interruptible(body, what: str) -> bool:
    """Run ``body()`` with SIGTERM raised as KeyboardInterrupt (a run is stopped cleanly either
    way: :func:`run_trial` stops its processes); True when it finished, False when interrupted
    (said on stderr: the results so far follow)."""
    old_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        body()
        return True
    except KeyboardInterrupt:
        sys.stderr.write(f"\ninterrupted: the running {what} was stopped; partial results follow\n")
        return False
    finally:
        signal.signal(signal.SIGTERM, old_term)

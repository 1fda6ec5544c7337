"""Shared by the resumable-job tests: a config that commits often, and a run SIGKILLed mid-way then rerun."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import tomllib
from pathlib import Path

from jaxho.config import DEFAULT_CONFIG, config_from_dict
from jaxho.data import Store, StoreError


def frequent_commit_config(tmp: Path) -> tuple[Path, object]:
    """``configs/default.toml`` committing every 2 attempts (0.2 s) in chunks of 8, written to ``tmp/cfg.toml``."""
    raw = tomllib.loads(DEFAULT_CONFIG.read_text())
    raw["data"].update({"commit_every": 2, "commit_seconds": 0.2, "chunk": 8})
    path = tmp / "cfg.toml"
    lines = []

    def table(name, vals):
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {json.dumps(v)}" for k, v in vals.items() if not isinstance(v, dict))
        for k, v in vals.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for section, vals in raw.items():
        table(section, vals)
    path.write_text("\n".join(lines) + "\n")
    return path, config_from_dict(raw)


def kill_mid_run_then_resume(cmd: list[str], out: Path, after: int = 4, wait: float = 300) -> tuple[Store, subprocess.CompletedProcess]:
    """Start ``cmd`` (a job writing the store ``out``) in its own process group, SIGKILL the group once
    ``after`` attempts are committed, then run ``cmd`` again to the end. Returns the store as the kill
    left it and the rerun's completed process (its return code is asserted to be 0)."""
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + wait
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        try:
            if Store.open(out).committed >= after:
                break
        except StoreError:
            continue
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(0.5)
    before = Store.open(out)
    rc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert rc.returncode == 0, rc.stderr[-2000:]
    return before, rc

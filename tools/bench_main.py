"""Time the README's main command as a new user meets it: a fresh clone of HEAD, then `bash tools/main.sh`
(venv set-up, then `ugt pipeline --preset smoke` on the default library, vision branch included).

    python tools/bench_main.py --out docs/results/smoke_pipeline_cpu.json

Records the wall time, each stage's seconds (the pipeline's own `stage seconds:` line), the set-up and imports
(wall minus the stages), the exit code and the report's path. The clone goes to a temporary folder that is
removed afterwards (``--keep`` keeps it); pip's cache is whatever this machine has.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

from provenance import ROOT, cpu_model, git_commit  # tools/provenance.py (the script's folder is on sys.path)
from ugt import stack_versions


def stage_seconds(output: str) -> dict[str, float]:
    """The pipeline's last `stage seconds: name 1.2, other name 3.4` line as a dict."""
    lines = [ln for ln in output.splitlines() if ln.startswith("stage seconds:")]
    if not lines:
        return {}
    out = {}
    for item in lines[-1].split(":", 1)[1].split(","):
        m = re.fullmatch(r"\s*(.+?)\s+([0-9.]+)\s*", item)
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result JSON")
    ap.add_argument("--keep", action="store_true", help="keep the clone (its runs/smoke and .venv)")
    a = ap.parse_args(argv)
    commit = git_commit(short=True)
    work = Path(tempfile.mkdtemp(prefix="ugt_main_"))
    clone = work / "ugt"
    try:
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        print(f"bench_main: fresh clone of {commit} in {clone}; running bash tools/main.sh", flush=True)
        env = {k: v for k, v in os.environ.items() if k not in ("UGT_VENV", "UGT_RUN_DIR", "VIRTUAL_ENV")}
        load_before = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.Popen(["bash", "tools/main.sh"], cwd=clone, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        lines = []
        for line in proc.stdout:  # shown as it runs: the main job takes minutes
            sys.stdout.write(line)
            lines.append(line)
        rc = proc.wait()
        wall = time.perf_counter() - t0
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    output = "".join(lines)
    stages = stage_seconds(output)
    report = [ln.split(":", 1)[1].strip() for ln in output.splitlines() if ln.startswith("report:")]
    res = {
        "benchmark": "bash tools/main.sh from a fresh clone (set-up + ugt pipeline --preset smoke on the default "
                     "library, its vision branch included)",
        "command": "python tools/bench_main.py --out " + str(a.out),
        "machine": {"cpu_model": cpu_model(), "cores": os.cpu_count(), "gpu": None,
                    # other jobs on the same cores slow every stage: the 1-minute load when it started and ended
                    "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)]},
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "versions": stack_versions(),
        "commit": commit,
        "total_wall_s": round(wall, 1),
        "stage_seconds": stages,
        "vision_stages_s": round(sum(v for k, v in stages.items() if "vision" in k or k in ("encoder pairs",
                                                                                            "encoder v")), 1),
        "setup_and_imports_s": round(wall - sum(stages.values()), 1),
        "setup_note": "total wall minus the pipeline's stage seconds: the venv set-up (packages from this "
                      "machine's index and pip cache) plus process start-up and imports",
        "exit_code": rc,
        "report": os.path.relpath(report[-1], clone) if report else None,
    }
    print(json.dumps(res, indent=1))
    sys.path.insert(0, str(ROOT))
    from ugt.io import atomic_write_json

    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out, res)
    return 0 if rc == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

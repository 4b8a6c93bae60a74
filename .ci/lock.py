"""Regenerate requirements.lock: the full pinned set pip resolves for the project, named as the
index names it. (`pip freeze` can't be used: the ROS wheels carry dist-info names such as
`action_msgs` that the index doesn't serve.) Usage: .venv/bin/python .ci/lock.py"""
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXTRA = ["maturin==1.16.0"]  # builds sim/native

with tempfile.TemporaryDirectory() as tmp:
    report = Path(tmp) / "report.json"
    subprocess.run([sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet",
                    "--report", str(report), "-e", f"{ROOT}[test]", *EXTRA], check=True)
    pins = set()
    for item in json.loads(report.read_text())["install"]:
        name, ver = item["metadata"]["name"], item["metadata"]["version"]
        if name.lower().startswith("pico"):
            continue
        fname = item["download_info"]["url"].rsplit("/", 1)[-1]
        project = fname.split("-")[0] if fname.endswith(".whl") else name
        pins.add(f"{project.replace('_', '-').lower()}=={ver}")
(ROOT / "requirements.lock").write_text("".join(f"{p}\n" for p in sorted(pins)))
print(f"requirements.lock: {len(pins)} pins")

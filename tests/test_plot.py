"""`pico plot`: eval results (JSON or a model card) against the paper, and training curves."""
import json
import subprocess
import sys

import pytest
from PIL import Image

from sim.paper import PICO_CA, PICO_SR
from sim.plot import load_cells, plot_eval, plot_log


def test_paper_figures_are_the_papers():  # FACTS section 1, Table I
    assert PICO_SR == {8: (100, 96, 55, 25), 16: (100, 95, 57, 7), 32: (100, 75, 19, 0), 64: (83, 13, 0, 0)}
    assert PICO_CA == {8: (0.59, 0.62, 1.31, 2.32)}


def _cells(sr):
    return [{"size": 20, "agents": n, "density": d, "SR": sr, "CA": 1.0} for n in (8, 16) for d in (0.0, 0.1)]


def test_load_cells_from_an_eval_json_and_a_card(tmp_path):
    ev, card = tmp_path / "ev.json", tmp_path / "card.json"
    ev.write_text(json.dumps({"cells": _cells(50.0)}))
    card.write_text(json.dumps({"eval": {"cells": _cells(40.0)}, "eval_unstick": {"cells": _cells(60.0)}}))
    assert [c["SR"] for c in load_cells(ev)] == [50.0] * 4
    assert load_cells(card)[0]["SR"] == 40.0 and load_cells(card, "eval_unstick")[0]["SR"] == 60.0
    with pytest.raises(ValueError, match="no per-cell results"):
        load_cells(card, "nope")


def test_plot_eval_one_panel_per_agent_count(tmp_path):
    out = plot_eval([("a", _cells(50.0)), ("b", _cells(70.0))], tmp_path / "p" / "sr.png")
    with Image.open(out) as im:
        assert im.size == (int(3.2 * 2 * 110), int(2.8 * 110))  # 2 panels in a row, dpi 110
    with pytest.raises(ValueError, match="no cells"):
        plot_eval([("a", [])], tmp_path / "x.png")


def test_plot_log_and_the_cli(tmp_path):
    log = tmp_path / "log.jsonl"
    rows = [{"split": "train", "elapsed_s": 6.0 * i, "loss": 1.0 / (i + 1), "acc_action": 0.5} for i in range(5)]
    log.write_text("\n".join(json.dumps(r) for r in rows + [{"split": "val", "elapsed_s": 30, "loss": 0.3}]))
    with Image.open(plot_log(log, tmp_path / "t.png", ["loss", "acc_action"])) as im:
        assert im.size == (int(3.4 * 2 * 110), int(2.8 * 110))
    card = tmp_path / "card.json"
    card.write_text(json.dumps({"eval": {"cells": _cells(40.0)}, "eval_unstick": {"cells": _cells(60.0)}}))
    r = subprocess.run([sys.executable, "-m", "pico_ros.cli", "plot", f"plain={card}", f"u={card}#eval_unstick",
                        "--out", str(tmp_path / "c.png")], capture_output=True, text=True)
    assert r.returncode == 0 and (tmp_path / "c.png").is_file(), r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    r = subprocess.run([sys.executable, "-m", "pico_ros.cli", "plot", str(bad), "--out", str(tmp_path / "b.png")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.startswith("pico plot:") and "Traceback" not in r.stderr

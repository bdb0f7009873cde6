"""Issue 16, "Hard real images": tofcal's IR detection against a careful person with OpenCV.

Views made from the real IR sets in ../shared/data (tests/hard_images.py: a saturated hot
spot on or beside the board, a quarter to a half of the board cut off, the exposure
darkened 8-32x with read noise, and combinations), each scored against the corners tofcal
detects in the untouched image (the reference; crops shift it). Per condition: views
found by tofcal (``tofcal.detect.checkerboard.detect_checkerboard``, ``partial=True`` on the
cut views) and by the baseline (``hard_images.careful_person``), the views only one of
them finds (named), the views where tofcal returned corners with a wrong id or off the
reference ("tofcal wrong": a misplaced partial board), and the median RMS corner error
against the reference.

    python bench/hard.py            # prints the table (markdown) and writes bench/out/hard.json
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for p in (REPO, REPO / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

#: views per set (n, stride over the sorted IR files)
PLAN = {"kinect2-alberttjc": (6, 7), "poveryang-tof100": (5, 3), "digua-tof-rgb": (3, 3)}


def run_hard(data: Path, plan: dict[str, tuple[int, int]] | None = None,
             conditions: tuple[str, ...] | None = None) -> dict[str, Any]:
    import hard_images as H
    from tofcal.board import Board
    from tofcal.detect.checkerboard import detect_checkerboard

    plan = plan or PLAN
    conditions = conditions or H.CONDITIONS
    rows: list[dict[str, Any]] = []
    for name, (n, stride) in plan.items():
        if not (data / name).is_dir():
            continue
        board = Board.parse(H.SETS[name][0])
        for stem, im in H.load_set(data, name, n, stride=stride):
            ref = detect_checkerboard(im, board, camera="ir")
            if not ref.found:
                continue
            for cond in conditions:
                mv = H.make_view(im, ref.points_px, cond, seed=int(stem))
                t0 = time.perf_counter()
                d = detect_checkerboard(mv.image, board, camera="ir", partial="crop" in cond)
                t_tofcal = time.perf_counter() - t0
                s_t = H.score(mv, d.points_px if d.found else None, d.ids if d.found else None)
                t0 = time.perf_counter()
                bp, bname = H.careful_person(mv.image, board.pattern_size, partial="crop" in cond)
                t_base = time.perf_counter() - t0
                s_b = H.score(mv, bp)
                print(f"hard: {name} {stem} {cond}: tofcal {int(s_t.found)} ({t_tofcal:.1f} s), "
                      f"person {int(s_b.found)} ({t_base:.1f} s)", file=sys.stderr, flush=True)
                rows.append({"set": name, "view": stem, "condition": cond, "params": mv.params,
                             "tofcal": {"found": s_t.found, "rms_px": s_t.rms_px, "method": d.method,
                                        # a detection with a wrong id or a corner off the reference
                                        "wrong": bool(d.found and (not s_t.ids_ok or s_t.n_wrong > 0)),
                                        "n": s_t.n_matched, "time_s": t_tofcal},
                             "baseline": {"found": s_b.found, "rms_px": s_b.rms_px, "method": bname,
                                          "n": s_b.n_matched, "time_s": t_base}})
    return {"rows": rows, "table": table(rows, conditions)}


def table(rows: list[dict[str, Any]], conditions) -> list[dict[str, Any]]:
    out = []
    for cond in conditions:
        rs = [r for r in rows if r["condition"] == cond]
        if not rs:
            continue

        def med(who):
            v = [r[who]["rms_px"] for r in rs if r[who]["found"]]
            return float(np.median(v)) if v else float("nan")

        out.append({"condition": cond, "views": len(rs),
                    "tofcal": sum(r["tofcal"]["found"] for r in rs),
                    "baseline": sum(r["baseline"]["found"] for r in rs),
                    "only_tofcal": [f"{r['set']}/{r['view']}" for r in rs if r["tofcal"]["found"] and not r["baseline"]["found"]],
                    "only_baseline": [f"{r['set']}/{r['view']}" for r in rs if r["baseline"]["found"] and not r["tofcal"]["found"]],
                    "tofcal_wrong": [f"{r['set']}/{r['view']}" for r in rs if r["tofcal"].get("wrong")],
                    "tofcal_rms_px": med("tofcal"), "baseline_rms_px": med("baseline")})
    return out


def markdown(t: list[dict[str, Any]]) -> str:
    L = ["| condition | views | tofcal found | careful person found | only tofcal | only the person | "
         "tofcal wrong | tofcal median RMS (px) | person median RMS (px) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in t:
        L.append(f"| {r['condition']} | {r['views']} | {r['tofcal']} | {r['baseline']} | "
                 f"{', '.join(r['only_tofcal']) or '-'} | {', '.join(r['only_baseline']) or '-'} | "
                 f"{', '.join(r.get('tofcal_wrong', [])) or '-'} | "
                 f"{r['tofcal_rms_px']:.3f} | {r['baseline_rms_px']:.3f} |")
    return "\n".join(L)


if __name__ == "__main__":
    import os

    data = Path(os.environ.get("TOFCAL_SHARED_DATA", REPO.parent / "shared" / "data"))
    res = run_hard(data)
    out = REPO / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "hard.json").write_text(json.dumps(res, indent=1, default=float))
    print(markdown(res["table"]))

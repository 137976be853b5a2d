"""Markdown tables of the study's JSON lines. usage: summarise.py single|multi|bench FILE.jsonl ..."""

import collections
import json
import sys

import numpy as np


def single(rs):
    by = collections.defaultdict(list)
    for r in rs:
        by[(r["obj"], r["item"].split("/")[0])].append(r)
    print("| objective | rig | frames | optimum from the reference: median deg / cm | ends from +-2 deg / 10 cm: "
          "median deg / cm | ends rated above the reference |")
    print("|---|---|---|---|---|---|")
    for (o, g), v in sorted(by.items()):
        e = [x for r in v for x in r["ends"]]
        print(f"| {o} | {g} | {len(v)} | {np.median([r['opt_from_ref'][0] for r in v]):.2f} / "
              f"{np.median([r['opt_from_ref'][1] for r in v]):.1f} | {np.median([x['end'][0] for x in e]):.2f} / "
              f"{np.median([x['end'][1] for x in e]):.1f} | {sum(x['above_ref'] for x in e)}/{len(e)} |")


def multi(rs):
    print("| frames | objective | optimum from the reference deg / cm | rx ry rz (deg) | tx ty tz (cm) |")
    print("|---|---|---|---|---|")
    for r in rs:
        a = r["axes"]
        print(f"| {r['item']} | {r['obj']} | {r['opt_from_ref'][0]:.2f} / {r['opt_from_ref'][1]:.1f} | "
              + " ".join(f"{v:+.2f}" for v in a[:3]) + " | " + " ".join(f"{100 * v:+.1f}" for v in a[3:]) + " |")


def bench(rs):
    print("| run | start deg / cm | plan alone deg / cm | kept | final deg / cm | held-out t: full / rotation / "
          "translation (units) | s |")
    print("|---|---|---|---|---|---|---|")
    for r in rs:
        t = r["test"] or {}
        tt = (f"{t['full']['t']:.1f} / {t['rotation']['t']:.1f} / {t['translation']['t']:.1f} ({t['units']})"
              if t.get("full") else f"- ({t.get('units') or 0})")
        print(f"| {r['item']} #{r['seed']} | {r['start'][0]:.2f} / {r['start'][1]:.1f} | {r['plan'][0]:.2f} / "
              f"{r['plan'][1]:.1f} | {r['kept']} | {r['final'][0]:.2f} / {r['final'][1]:.1f} | {tt} | "
              f"{r['seconds']:.0f} |")
    s, p, f = (np.array([r[k] for r in rs]) for k in ("start", "plan", "final"))

    def worse(x):
        return int(np.sum((x[:, 0] > s[:, 0] + 0.05) | (x[:, 1] > s[:, 1] + 0.5)))

    print(f"\n{len(rs)} runs: median final {np.median(f[:, 0]):.2f} deg / {np.median(f[:, 1]):.1f} cm (plan alone "
          f"{np.median(p[:, 0]):.2f} / {np.median(p[:, 1]):.1f}); ended worse than the start (> 0.05 deg or > 0.5 cm): "
          f"final {worse(f)}, plan alone {worse(p)}; median {np.median([r['seconds'] for r in rs]):.1f} s a run")


if __name__ == "__main__":
    recs = [json.loads(line) for path in sys.argv[2:] for line in open(path)]
    {"single": single, "multi": multi, "bench": bench}[sys.argv[1]](recs)

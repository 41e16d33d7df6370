#!/usr/bin/env python3
"""Google Benchmark JSON -> CSV of medians (and a Markdown table on stdout).

usage: bench_report.py <in.json> <out.csv>

Keeps the median aggregate of each benchmark (run with --benchmark_repetitions=N). For bench_packer, each row also
gets its time relative to the seed-style baseline of the same scene and size (BM_seed_baseline/<scene>/<n>):
ratio_vs_seed = time / baseline time (< 1 is faster), speedup = baseline time / time.
"""
import csv
import json
import sys


def main(src, dst):
    with open(src) as f:
        data = json.load(f)
    rows = []
    for b in data["benchmarks"]:
        if b.get("run_type") == "aggregate" and b.get("aggregate_name") != "median":
            continue
        name = b.get("run_name", b["name"])
        rows.append({
            "name": name,
            "time": float(b["real_time"]),
            "unit": b.get("time_unit", "ns"),
            "items_per_second": float(b.get("items_per_second", 0.0)),
            "repetitions": b.get("repetitions", 1),
            "instances_written": b.get("instances_written", ""),
        })
    # Baseline per (scene, size): BM_seed_baseline/<scene>/<n>/real_time
    base = {}
    for r in rows:
        p = r["name"].split("/")
        if p[0] == "BM_seed_baseline":
            base[(p[1], p[2])] = r["time"]
    for r in rows:
        p = r["name"].split("/")
        key = None
        if p[0] == "BM_seed_baseline":
            key = (p[1], p[2])
        elif p[0] == "BM_rtas" and len(p) >= 4:
            key = (p[1], p[3])
        if key in base and r["time"] > 0:
            r["ratio_vs_seed"] = "%.3f" % (r["time"] / base[key])
            r["speedup"] = "%.2f" % (base[key] / r["time"])
        else:
            r["ratio_vs_seed"] = r["speedup"] = ""
    cols = ["name", "time", "unit", "items_per_second", "ratio_vs_seed", "speedup", "instances_written", "repetitions"]
    with open(dst, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, "") for c in cols})
    print("| benchmark | median | items/s | vs seed | speedup |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print("| %s | %.3f %s | %.3g | %s | %s |" % (r["name"].replace("/real_time", ""), r["time"], r["unit"],
                                                 r["items_per_second"], r["ratio_vs_seed"], r["speedup"]))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])

#!/usr/bin/env python3
"""Benchmark JSON -> CSV and Markdown (standard library only).

usage:
  bench_report.py <in.json> <out.csv>            one Google Benchmark JSON -> CSV of medians (+ a table on stdout)
  bench_report.py markdown <results_dir>         the tables of docs/PERFORMANCE.md from a scripts/bench run
  bench_report.py update <results_dir> <doc.md>  the same tables written into doc.md between the markers
                                                 <!-- bench:begin --> and <!-- bench:end -->

CSV mode keeps the median aggregate of each benchmark (run with --benchmark_repetitions=N). For bench_packer, each
row also gets its time relative to the seed-style baseline of the same scene and size (BM_seed_baseline/<scene>/<n>):
ratio_vs_seed = time / baseline time (< 1 is faster), speedup = baseline time / time; and its throughput relative
to a memcpy of the same instance bytes (BM_memcpy/<scene>/<n>): vs_memcpy = memcpy time / time (1 = as fast as the
copy).

A results directory (scripts/bench) holds meta.json (machine, date, command), bench_packer.json (Google Benchmark)
and bench_gpu.json (bench/gpu/bench_gpu --json).
"""
import csv
import json
import os
import sys

BEGIN = "<!-- bench:begin -->"
END = "<!-- bench:end -->"


def medians(data):
    """Google Benchmark JSON -> list of rows (the median aggregate, or the single run)."""
    rows = []
    for b in data["benchmarks"]:
        if b.get("run_type") == "aggregate" and b.get("aggregate_name") != "median":
            continue
        name = b.get("run_name", b["name"])
        rows.append({
            "name": name,
            "time": float(b["real_time"]),
            "cpu_time": float(b.get("cpu_time", 0.0)),
            "unit": b.get("time_unit", "ns"),
            "items_per_second": float(b.get("items_per_second", 0.0)),
            "repetitions": b.get("repetitions", 1),
            "instances_written": b.get("instances_written", ""),
        })
    return rows


def key_of(name):
    """(benchmark, scene, mode, n) of a bench_packer row name, e.g. BM_rtas/seed/plain/1000/real_time."""
    p = name.split("/")
    if p[0] in ("BM_seed_baseline", "BM_memcpy") and len(p) >= 3:
        return p[0], p[1], "", p[2]
    if p[0] == "BM_rtas" and len(p) >= 4:
        return p[0], p[1], p[2], p[3]
    return None


def csv_mode(src, dst):
    with open(src) as f:
        rows = medians(json.load(f))
    base, copy = {}, {}
    for r in rows:
        k = key_of(r["name"])
        if k and k[0] == "BM_seed_baseline":
            base[(k[1], k[3])] = r["time"]
        if k and k[0] == "BM_memcpy":
            copy[(k[1], k[3])] = r["time"]
    for r in rows:
        k = key_of(r["name"])
        sk = (k[1], k[3]) if k else None
        r["ratio_vs_seed"] = r["speedup"] = r["vs_memcpy"] = ""
        if sk in base and r["time"] > 0 and k[0] != "BM_memcpy":
            r["ratio_vs_seed"] = "%.3f" % (r["time"] / base[sk])
            r["speedup"] = "%.2f" % (base[sk] / r["time"])
        if sk in copy and r["time"] > 0:
            r["vs_memcpy"] = "%.3f" % (copy[sk] / r["time"])
    cols = ["name", "time", "cpu_time", "unit", "items_per_second", "ratio_vs_seed", "speedup", "vs_memcpy",
            "instances_written", "repetitions"]
    with open(dst, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, "") for c in cols})
    print("| benchmark | median | items/s | vs seed | speedup | vs memcpy |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print("| %s | %.3f %s | %.3g | %s | %s | %s |" % (r["name"].replace("/real_time", ""), r["time"], r["unit"],
                                                      r["items_per_second"], r["ratio_vs_seed"], r["speedup"],
                                                      r["vs_memcpy"]))


def to_ms(t, unit):
    return t * {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[unit]


def fmt_ms(v):
    if v is None:
        return "n/a"
    return "%.4f" % v if v < 0.1 else "%.3f" % v if v < 10 else "%.1f" % v


def fmt_n(n):
    n = int(n)
    return "%dM" % (n // 1000000) if n % 1000000 == 0 else "%dk" % (n // 1000) if n % 1000 == 0 else str(n)


def packer_tables(path, out):
    with open(path) as f:
        rows = medians(json.load(f))
    t = {}
    for r in rows:
        k = key_of(r["name"])
        if k:  # CPU time: single-threaded work, and on a shared machine real time also counts preemption
            t[k] = to_ms(r["cpu_time"] or r["time"], r["unit"])
    sizes = sorted({int(k[3]) for k in t})
    modes = ["plain", "coalesce", "morton", "both"]
    for scene, what in (("unique", "all-distinct scene (nothing coalesces)"),
                        ("seed", "seed-shaped scene (3 adjacent surfaces per placement; coalescing writes 1/3)")):
        out.append("")
        out.append("P1, %s. Each cell: median CPU ms (throughput relative to the memcpy: memcpy time / "
                   "time; goal for plain >= 0.5x)." % what)
        out.append("")
        out.append("| N | memcpy | seed loop | " + " | ".join(modes) + " |")
        out.append("|---|---:|---:|" + "---:|" * len(modes))
        for n in sizes:
            c = t.get(("BM_memcpy", scene, "", str(n)))
            cells = []
            for b, m in [("BM_seed_baseline", "")] + [("BM_rtas", m) for m in modes]:
                v = t.get((b, scene, m, str(n)))
                cells.append("n/a" if v is None else "%s (%.2fx)" % (fmt_ms(v), c / v) if c else fmt_ms(v))
            out.append("| %s | %s | %s |" % (fmt_n(n), fmt_ms(c), " | ".join(cells)))


def gpu_tables(path, out):
    with open(path) as f:
        data = json.load(f)
    sec = data["sections"]
    dev = sec.get("device", {})
    out.append("")
    out.append("P2, BLAS batches on %s (%s), %s reps (median), validation %s. rtas = `blas_builder::record_builds`; "
               "limit = raw Vulkan (sizes queried, structures at 256-aligned offsets of one pre-allocated buffer, "
               "one build call, one pre-allocated scratch buffer). Goals: CPU <= 1.5x, GPU <= 1.1x."
               % (dev.get("name", "?"), dev.get("driver_info", "?"), dev.get("reps", "?"),
                  "on" if dev.get("validation") else "off"))
    out.append("")
    out.append("| batch | meshes | M triangles | record CPU ms rtas / limit | CPU ratio | record-only CPU ms "
               "rtas / limit | record-only ratio | GPU ms rtas / limit | GPU ratio |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    limits = [(k, v) for k, v in sec.items() if k.startswith("limit_")]
    for k, v in limits:
        out.append("| %s | %d | %.2f | %s / %s | %.2fx | %s / %s | %.2fx | %s / %s | %.2fx |" % (
            k[len("limit_"):], v["meshes"], v["triangles"] * 1e-6, fmt_ms(v["rtas_record_cpu_ms"]),
            fmt_ms(v["limit_record_cpu_ms"]), v["cpu_ratio"], fmt_ms(v.get("rtas_record_only_ms")),
            fmt_ms(v.get("limit_record_only_ms")), v.get("record_only_ratio", float("nan")),
            fmt_ms(v["rtas_gpu_ms"]), fmt_ms(v["limit_gpu_ms"]), v["gpu_ratio"]))
    out.append("")
    out.append("Where record time goes (ms, through a timed dispatch table; the timers add a little to both). "
               "Driver = time inside the Vulkan calls, which the limit pays too; own = total - driver.")
    out.append("")
    out.append("| batch | who | total | sizes | create | AS address | vkCmd* | own | own / mesh | of which sub-allocation |")
    out.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k, v in limits:
        for who in ("rtas", "limit"):
            p = "profile_%s_" % who
            sub = fmt_ms(v["profile_rtas_suballoc_ms"]) if who == "rtas" else "-"
            out.append("| %s | %s | %s | %s | %s | %s | %s | %s | %.2f us | %s |" % (
                k[len("limit_"):], who, fmt_ms(v[p + "total_ms"]), fmt_ms(v[p + "driver_sizes_ms"]),
                fmt_ms(v[p + "driver_create_ms"]), fmt_ms(v[p + "driver_address_ms"]), fmt_ms(v[p + "driver_cmd_ms"]),
                fmt_ms(v[p + "own_ms"]), v[p + "own_ms"] * 1e3 / v["meshes"], sub))
    blas = [(k, v) for k, v in sec.items() if k.startswith("blas_")]
    if blas:
        out.append("")
        out.append("The seed's way (per-mesh submit + wait) against rtas, same run:")
        out.append("")
        out.append("| batch | seed CPU ms | rtas CPU ms | seed / rtas | seed GPU ms (sum) | rtas GPU ms | seed / rtas |")
        out.append("|---|---:|---:|---:|---:|---:|---:|")
        for k, v in blas:
            out.append("| %s | %s | %s | %.1fx | %s | %s | %.1fx |" % (
                k[len("blas_"):], fmt_ms(v["seed_cpu_ms"]), fmt_ms(v["rtas_cpu_ms"]), v["speedup_cpu"],
                fmt_ms(v["seed_gpu_sum_ms"]), fmt_ms(v["rtas_gpu_ms"]), v["speedup_gpu"]))


def markdown(results):
    out = []
    meta_path = os.path.join(results, "meta.json")
    meta = {}
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            meta = json.load(f)
    out.append("Generated by `bench/bench_report.py` from `%s`." % meta.get("results", results))
    for k in ("machine", "cpus", "date", "compiler", "command", "load"):
        if k in meta:
            out.append("- %s: %s" % (k, meta[k]))
    p = os.path.join(results, "bench_packer.json")
    if os.path.exists(p):
        packer_tables(p, out)
    g = os.path.join(results, "bench_gpu.json")
    if os.path.exists(g):
        gpu_tables(g, out)
    return "\n".join(out) + "\n"


def update(results, doc):
    with open(doc) as f:
        text = f.read()
    b, e = text.find(BEGIN), text.find(END)
    if b < 0 or e < b:
        sys.exit("bench_report.py: %s has no %s ... %s block" % (doc, BEGIN, END))
    text = text[:b + len(BEGIN)] + "\n" + markdown(results) + text[e:]
    with open(doc, "w") as f:
        f.write(text)
    print("updated %s" % doc)


if __name__ == "__main__":
    a = sys.argv[1:]
    if len(a) == 2 and a[0] == "markdown":
        sys.stdout.write(markdown(a[1]))
    elif len(a) == 3 and a[0] == "update":
        update(a[1], a[2])
    elif len(a) == 2:
        csv_mode(a[0], a[1])
    else:
        sys.exit(__doc__)

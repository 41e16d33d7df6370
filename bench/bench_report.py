#!/usr/bin/env python3
"""Benchmark JSON -> CSV and Markdown (standard library only).

usage:
  bench_report.py <in.json> <out.csv>            one Google Benchmark JSON -> CSV of medians (+ a table on stdout)
  bench_report.py markdown <results_dir>         the tables of docs/PERFORMANCE.md from a scripts/bench run
  bench_report.py update <results_dir> <doc.md>  the same tables written into doc.md between the markers
                                                 <!-- bench:begin --> and <!-- bench:end -->
  bench_report.py plots <bench_gpu.json> <dir>   SVG plots of a bench_gpu --json run, for what it holds:
                                                 p3_streaming.svg (section 8), p6_frame.svg (section 6),
                                                 p8_trace_order.svg (section 4)

CSV mode keeps the median aggregate of each benchmark (run with --benchmark_repetitions=N). For bench_packer, each
row also gets its time relative to the seed-style baseline of the same scene and size (BM_seed_baseline/<scene>/<n>):
ratio_vs_seed = time / baseline time (< 1 is faster), speedup = baseline time / time; and its throughput relative
to a memcpy of the same instance bytes (BM_memcpy/<scene>/<n>): vs_memcpy = memcpy time / time (1 = as fast as the
copy).

A results directory (scripts/bench) holds meta.json (machine, date, command), bench_packer.json (Google Benchmark)
and bench_gpu.json (bench/gpu/bench_gpu --json).

Plots mode writes plain SVG (text, no scripts, no external fonts), titled with the device and the run's date:
P3, the per-frame BLAS GPU time of each streaming strategy over frames (log scale, the budget and its 1.25x cap as
horizontal lines) above the meshes ready over frames; P6, library CPU against GPU time per frame for each path and
motion; P8, trace time of Morton-ordered against shuffled instances per tracer.
"""
import csv
import json
import math
import os
import sys
from xml.sax.saxutils import escape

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


# ------------------------------------------------------------------------------------------------- SVG plots

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#7f7f7f"]


def num(v):
    """A coordinate: one decimal, no trailing zero."""
    t = "%.1f" % v
    return t[:-2] if t.endswith(".0") else t


class Svg:
    """An SVG document of absolutely placed elements; str() is its text."""

    def __init__(self, width, height):
        self.width, self.height, self.items = width, height, []

    def text(self, x, y, s, size=12, anchor="start", weight=None, fill="#222", rotate=False):
        attrs = ' font-size="%d" text-anchor="%s" fill="%s"' % (size, anchor, fill)
        if weight:
            attrs += ' font-weight="%s"' % weight
        if rotate:
            attrs += ' transform="rotate(-90 %s %s)"' % (num(x), num(y))
        self.items.append('<text x="%s" y="%s"%s>%s</text>' % (num(x), num(y), attrs, escape(str(s))))

    def line(self, x1, y1, x2, y2, stroke="#222", width=1, dash=None):
        d = ' stroke-dasharray="%s"' % dash if dash else ""
        self.items.append('<line x1="%s" y1="%s" x2="%s" y2="%s" stroke="%s" stroke-width="%s"%s/>' % (
            num(x1), num(y1), num(x2), num(y2), stroke, width, d))

    def rect(self, x, y, w, h, fill, stroke="none", title=None):
        t = "<title>%s</title>" % escape(title) if title else ""
        self.items.append('<rect x="%s" y="%s" width="%s" height="%s" fill="%s" stroke="%s">%s</rect>' % (
            num(x), num(y), num(max(w, 0)), num(max(h, 0)), fill, stroke, t))

    def polyline(self, points, stroke, width=1.2, dash=None, opacity=None):
        if not points:
            return
        d = ' stroke-dasharray="%s"' % dash if dash else ""
        o = ' stroke-opacity="%s"' % opacity if opacity else ""
        pts = " ".join("%s,%s" % (num(x), num(y)) for x, y in points)
        self.items.append('<polyline points="%s" fill="none" stroke="%s" stroke-width="%s" '
                          'stroke-linejoin="round"%s%s/>' % (pts, stroke, width, d, o))

    def __str__(self):
        return ('<svg xmlns="http://www.w3.org/2000/svg" width="%d" height="%d" viewBox="0 0 %d %d" '
                'font-family="DejaVu Sans, Arial, sans-serif">\n<rect width="100%%" height="100%%" fill="#fff"/>\n'
                % (self.width, self.height, self.width, self.height) + "\n".join(self.items) + "\n</svg>\n")


class Scale:
    """Maps [lo, hi] onto pixels [a, b], linearly or by log10 (values <= lo pinned at lo)."""

    def __init__(self, lo, hi, a, b, log=False):
        self.lo, self.hi, self.a, self.b, self.log = lo, hi, a, b, log

    def __call__(self, v):
        if self.log:
            v = max(v, self.lo)
            t = (math.log10(v) - math.log10(self.lo)) / (math.log10(self.hi) - math.log10(self.lo))
        else:
            t = (v - self.lo) / (self.hi - self.lo) if self.hi > self.lo else 0.0
        return self.a + t * (self.b - self.a)

    def ticks(self):
        if self.log:
            d0, d1 = int(round(math.log10(self.lo))), int(round(math.log10(self.hi)))
            return [10.0 ** d for d in range(d0, d1 + 1)]
        step = nice_step(self.hi - self.lo, 6)
        t, out = math.ceil(self.lo / step) * step, []
        while t <= self.hi + step * 1e-9:
            out.append(t)
            t += step
        return out


def nice_step(span, count):
    """A step of 1, 2 or 5 times a power of ten giving about `count` intervals over span."""
    if span <= 0:
        return 1.0
    raw = span / count
    p = 10.0 ** math.floor(math.log10(raw))
    return next(m * p for m in (1, 2, 5, 10) if m * p >= raw)


def log_range(values, floor):
    """Decades around the positive values (at least `floor`)."""
    pos = [v for v in values if v and v > 0] or [floor]
    lo = 10.0 ** math.floor(math.log10(max(min(pos), floor)))
    hi = 10.0 ** math.ceil(math.log10(max(pos)))
    return lo, hi if hi > lo else lo * 10


def fmt_tick(v):
    if v == 0:
        return "0"
    if abs(v) >= 1e6 and v % 1e6 == 0:
        return "%gM" % (v / 1e6)
    if abs(v) >= 1e4 and v % 1e3 == 0:
        return "%gk" % (v / 1e3)
    return "%g" % v


def fmt_bytes(b):
    return "%.1f KiB" % (b / 1024.0) if b < 1048576 else "%.2f MiB" % (b / 1048576.0)


def axes(svg, xs, ys, xlabel, ylabel):
    """Frame, grid, ticks and labels of one panel (the scales give its pixel box)."""
    x0, x1, y0, y1 = xs.a, xs.b, ys.b, ys.a  # ys runs bottom (a) to top (b)
    for t in ys.ticks():
        y = ys(t)
        svg.line(x0, y, x1, y, stroke="#e3e3e3")
        svg.line(x0 - 4, y, x0, y)
        svg.text(x0 - 7, y + 4, fmt_tick(t), size=11, anchor="end")
    for t in xs.ticks():
        x = xs(t)
        svg.line(x, y0, x, y1, stroke="#f0f0f0")
        svg.line(x, y1, x, y1 + 4)
        svg.text(x, y1 + 17, fmt_tick(t), size=11, anchor="middle")
    svg.line(x0, y1, x1, y1)
    svg.line(x0, y0, x0, y1)
    svg.text((x0 + x1) / 2, y1 + 34, xlabel, size=12, anchor="middle")
    svg.text(x0 - 46, (y0 + y1) / 2, ylabel, size=12, anchor="middle", rotate=True)


def decimate(points, width_px):
    """At most the first, lowest, highest and last point per pixel column: the shape, spikes included."""
    if len(points) <= 2 * width_px:
        return points
    out, col = [], []
    for p in points:
        if col and int(p[0]) != int(col[0][0]):
            out.extend(keep_extremes(col))
            col = []
        col.append(p)
    out.extend(keep_extremes(col))
    return out


def keep_extremes(col):
    keep = sorted({0, len(col) - 1, min(range(len(col)), key=lambda i: col[i][1]),
                   max(range(len(col)), key=lambda i: col[i][1])})
    return [col[i] for i in keep]


def legend(svg, x, y, entries):
    """Entries (colour, dash, title, detail lines) in a column from (x, y)."""
    for colour, dash, title, details in entries:
        svg.line(x, y - 4, x + 22, y - 4, stroke=colour, width=2.5, dash=dash)
        svg.text(x + 28, y, title, size=12, weight="bold")
        for d in details:
            y += 15
            svg.text(x + 28, y, d, size=11, fill="#444")
        y += 24
    return y


def title_of(data, what):
    dev = data["sections"].get("device", {})
    date = dev.get("date_utc", "?").replace("T", " ").replace("Z", " UTC")
    machine = "%s (%s)" % (dev.get("name", "?"), dev.get("driver_info", dev.get("driver_name", "?")))
    return what, "%s, %s, %s mode, --reps %s" % (machine, date, dev.get("mode", "?"), dev.get("reps", "?"))


def head(svg, data, what):
    t, sub = title_of(data, what)
    svg.text(20, 26, t, size=16, weight="bold")
    svg.text(20, 45, sub, size=12, fill="#444")


def plot_stream(data, name):
    """P3: per-frame BLAS GPU time per strategy (log), and meshes ready per strategy, over frames."""
    sec = data["sections"][name]
    runs = sec["strategies"]
    budget, cap, n = sec["budget_ms"], sec["cap_ms"], int(sec["meshes"])
    svg = Svg(1040, 760)
    head(svg, data, "P3 streaming: per-frame BLAS build GPU time, %d meshes arriving until frame %d"
         % (n, sec["last_arrival_frame"]))
    # The top panel shows the frames of all but a run more than twice as long as the next (one per frame, say),
    # so that the budgets' frames stay apart; the panel below shows every run whole.
    lengths = sorted(len(r["gpu_ms"]) for r in runs.values())
    frames = lengths[-1]
    shown = lengths[-2] if len(lengths) > 1 and lengths[-1] > 2 * lengths[-2] else frames
    shown = max(shown, int(sec["last_arrival_frame"]))
    xs = Scale(0, shown, 80, 700)
    lo, hi = log_range([v for r in runs.values() for v in r["gpu_ms"]] + [cap], 1e-3)
    ys = Scale(lo, hi, 440, 70, log=True)
    axes(svg, xs, ys, "frame" if shown == frames else "frame (the first %d; every frame below)" % shown,
         "BLAS GPU time per frame (ms, log)")
    entries = []
    for i, (key, r) in enumerate(runs.items()):
        colour = PALETTE[i % len(PALETTE)]
        pts = [(xs(k + 1), ys(v)) for k, v in enumerate(r["gpu_ms"][:shown])]
        svg.polyline(decimate(pts, xs.b - xs.a), colour, width=1, opacity=0.85)
        details = ["all ready at frame %d; mean wait %.0f frames" % (r["ready_frame"], r["mean_wait_frames"]),
                   "largest %.2fx, p95 %.2fx of the budget" % (r["max_over_budget"], r["p95_over_budget"])]
        if r.get("lone_frames"):
            details.append("%d lone-job frames; the others:" % r["lone_frames"])
            details.append("  largest %.2fx, p95 %.2fx of the budget" % (
                r["max_other_over_budget"], r.get("p95_other_over_budget", float("nan"))))
        entries.append((colour, None, r.get("name", key), details))
    svg.line(xs.a, ys(budget), xs.b, ys(budget), stroke="#000", width=1.5, dash="6,3")
    svg.text(xs.b - 4, ys(budget) + 13, "budget %g ms" % budget, size=11, anchor="end")
    svg.line(xs.a, ys(cap), xs.b, ys(cap), stroke="#000", width=1.5, dash="2,3")
    svg.text(xs.b - 4, ys(cap) - 4, "1.25x budget", size=11, anchor="end")
    # Meshes ready, and requested, over frames: every frame of every run.
    xs = Scale(0, frames, 80, 700)
    rs = Scale(0, n, 680, 530)
    axes(svg, xs, rs, "frame", "meshes ready")
    req, total = [], 0
    for k, v in enumerate(sec.get("requested", [])):
        total += v
        req.append((xs(k + 1), rs(total)))
    if req:
        req.append((xs.b, rs(total)))
        svg.polyline(req, "#888", width=1.5, dash="4,3")
    for i, r in enumerate(runs.values()):
        pts = [(xs(k + 1), rs(v)) for k, v in enumerate(r["ready"])]
        svg.polyline(decimate(pts, xs.b - xs.a), PALETTE[i % len(PALETTE)], width=1.5)
    y = legend(svg, 730, 80, entries)
    legend(svg, 730, y, [("#000", "6,3", "budget %g ms" % budget, ["cap 1.25x = %g ms" % cap]),
                         ("#888", "4,3", "meshes requested", ["%d in frame 1, then bursts" % sec["first_frame_requests"]])])
    svg.text(20, 735, "Budgets: %s triangles and %s per frame, %g ms at the rate measured here (%.0f triangles/ms). "
             "Frames with no BLAS work sit at the floor." % (fmt_tick(round(sec["budget_triangles"])),
                                                            fmt_bytes(sec["budget_bytes"]), budget,
                                                            sec["rate_triangles_per_ms"]), size=11, fill="#444")
    svg.text(20, 751, "A lone-job frame holds one mesh larger than the budget alone (%d heroes of %s triangles): "
             "the goal (<= 1.25x) leaves those out." % (sec["heroes"], fmt_tick(sec["hero_triangles"])),
             size=11, fill="#444")
    return str(svg)


def bars(svg, xs_box, ys, groups, series, value_fmt):
    """Grouped bars: groups = [(label lines, [value per series])], series = [(name, colour)]."""
    x0, x1 = xs_box
    gw = (x1 - x0) / max(len(groups), 1)
    bw = min(28.0, gw * 0.8 / max(len(series), 1))
    for g, (label, values) in enumerate(groups):
        gx = x0 + g * gw + (gw - bw * len(series)) / 2
        for k, v in enumerate(values):
            if v is None:
                continue
            top = ys(v)
            svg.rect(gx + k * bw, top, bw - 2, ys.a - top, series[k][1], title="%s: %s" % (series[k][0], value_fmt(v)))
            svg.text(gx + k * bw + bw / 2 - 1, top - 3, value_fmt(v), size=9, anchor="middle", fill="#333")
        for i, line in enumerate(label):
            svg.text(x0 + g * gw + gw / 2, ys.a + 16 + 13 * i, line, size=10, anchor="middle")


def value_axis(svg, xs, ys, label, label_offset):
    """The value axis of a bar chart: grid lines at ys's ticks, the two axis lines, the label left of the axis."""
    for t in ys.ticks():
        svg.line(xs.a, ys(t), xs.b, ys(t), stroke="#e3e3e3")
        svg.text(xs.a - 7, ys(t) + 4, fmt_tick(t), size=11, anchor="end")
    svg.line(xs.a, ys.a, xs.b, ys.a)
    svg.line(xs.a, ys.a, xs.a, ys.b)
    svg.text(xs.a - label_offset, (ys.a + ys.b) / 2, label, size=12, anchor="middle", rotate=True)


def plot_trace(data, names):
    """P8: trace time of Morton-ordered against shuffled instances, per tracer and instance count."""
    sec = data["sections"]
    groups = []
    for k in names:
        v = sec[k]
        tracer = "ray query" if k.startswith("ray_query_") else "RT pipeline"
        groups.append(([tracer, "%s instances" % fmt_n(v["instances"]), "shuffled %.0fx" % v["shuffled_over_morton"]],
                       [v["morton_ms"], v["shuffled_ms"]]))
    svg = Svg(max(760, 150 * len(groups) + 200), 420)
    head(svg, data, "P8: trace time by instance order (%s rays, closest hit)" % fmt_tick(sec[names[0]]["rays"]))
    xs = Scale(0, 1, 80, svg.width - 170)
    ys = Scale(*log_range([x for _, vs in groups for x in vs], 1e-3), 350, 70, log=True)
    value_axis(svg, xs, ys, "trace time (ms, log)", 46)
    series = [("Morton-ordered", PALETTE[0]), ("shuffled", PALETTE[1])]
    bars(svg, (xs.a, xs.b), ys, groups, series, fmt_ms)
    legend(svg, xs.b + 20, 90, [(c, None, n, []) for n, c in series])
    return str(svg)


def plot_frame(data, names):
    """P6: library CPU against GPU time per frame, per path and motion, one panel per instance count."""
    sec = data["sections"]
    moves = [("static", "static"), ("one_percent", "1% moving"), ("all", "100% moving")]
    panels = []
    for k in names:
        v = sec[k]
        paths = []
        for key in v:
            if key.endswith("_cpu_ms"):
                p = key[:-len("_cpu_ms")]
                for m, _ in moves:
                    if p.endswith("_" + m):
                        p = p[:-len(m) - 1]
                if p not in paths:
                    paths.append(p)
        groups, captions = [], []  # captions: (path, first group, groups)
        for p in paths:
            first = len(groups)
            for m, label in moves:
                if "%s_%s_cpu_ms" % (p, m) in v:
                    groups.append(([label], [v["%s_%s_cpu_ms" % (p, m)], v.get("%s_%s_gpu_ms" % (p, m))]))
            captions.append((p.replace("_", " "), first, len(groups) - first))
        panels.append((v.get("instances", 0), groups, captions))
    width = max(760, 78 * max(len(g) for _, g, _ in panels) + 260)
    svg = Svg(width, 80 + 330 * len(panels))
    head(svg, data, "P6: the whole frame through the manager, library CPU against GPU time")
    series = [("library CPU", PALETTE[3]), ("GPU", PALETTE[0])]
    for i, (n, groups, captions) in enumerate(panels):
        top = 80 + 330 * i
        xs = Scale(0, 1, 80, width - 170)
        ys = Scale(*log_range([x for _, vs in groups for x in vs if x], 1e-4), top + 250, top + 20, log=True)
        value_axis(svg, xs, ys, "ms per frame (log)", 56)
        svg.text(xs.a, top + 10, "%s instances" % fmt_n(n), size=13, weight="bold")
        bars(svg, (xs.a, xs.b), ys, groups, series, fmt_ms)
        gw = (xs.b - xs.a) / max(len(groups), 1)
        for path, first, count in captions:
            a, b = xs.a + first * gw + 6, xs.a + (first + count) * gw - 6
            svg.line(a, ys.a + 24, b, ys.a + 24, stroke="#888")
            svg.text((a + b) / 2, ys.a + 38, path, size=11, anchor="middle", weight="bold")
        legend(svg, xs.b + 20, top + 40, [(c, None, s, []) for s, c in series])
    return str(svg)


def plots(src, out_dir):
    """The SVG plots of one bench_gpu JSON, for the sections it holds; returns the paths written."""
    with open(src) as f:
        data = json.load(f)
    sec = data["sections"]
    todo = []
    for k in sec:
        if k.startswith("stream_"):
            todo.append(("p3_streaming.svg" if len(todo) == 0 else "p3_%s.svg" % k, plot_stream(data, k)))
    frame = [k for k in sec if k.startswith("frame_")]
    if frame:
        todo.append(("p6_frame.svg", plot_frame(data, frame)))
    trace = [k for k in sec if k.startswith(("ray_query_", "rt_pipeline_"))]
    if trace:
        todo.append(("p8_trace_order.svg", plot_trace(data, trace)))
    os.makedirs(out_dir, exist_ok=True)
    written = []
    for name, text in todo:
        path = os.path.join(out_dir, name)
        with open(path, "w") as f:
            f.write(text)
        written.append(path)
        print("wrote %s (%d bytes)" % (path, len(text)))
    if not written:
        print("bench_report.py: %s has no section to plot (stream_*, frame_*, ray_query_* / rt_pipeline_*)" % src)
    return written


if __name__ == "__main__":
    a = sys.argv[1:]
    if len(a) == 2 and a[0] == "markdown":
        sys.stdout.write(markdown(a[1]))
    elif len(a) == 3 and a[0] == "update":
        update(a[1], a[2])
    elif len(a) == 3 and a[0] == "plots":
        plots(a[1], a[2])
    elif len(a) == 2:
        csv_mode(a[0], a[1])
    else:
        sys.exit(__doc__)

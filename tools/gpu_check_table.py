#!/usr/bin/env python3
"""Helper of tools/gpu-check: cache re-keying, result parsing and the final table.

Standard library only, except `rekey` (h5py: run on the build machine, /usr/bin/python3), so
the parsing and the table also run on a GPU machine with any Python 3.6+.

  gpu_check_table.py rekey SRC.h5 DSTDIR [--device gpu] [--use-device true]
                                                   copy a bench pile cache entry under another key
  gpu_check_table.py cachefile JSON                               print the JSON's cache_file
  gpu_check_table.py gtest JSON                                  "passed failed total" of a run
  gpu_check_table.py gomp LOG OUT.txt                             summarise GOMP_DEBUG launches
  gpu_check_table.py compare HOST.json DEV.json OUT.json [--first 10]
  gpu_check_table.py field JSON KEY[.KEY...]                      print one field ('' if absent)
  gpu_check_table.py pourrate JSON                                particle-steps/s of its pour
  gpu_check_table.py table OUTDIR                                 the final table (+ summary.json)
"""
import json
import os
import re
import sys

TARGET_PS = 2e9          # particle-steps/s the project aims at
H100_BW = 3.35e12        # B/s, H100 SXM HBM3
DEFAULT_BYTES = 1600.0   # B per particle-step: docs/performance.md's count for double state


# ---- pour cache re-keying -------------------------------------------------------------------
# host/checkpoint.cpp: FNV-1a 64 over the format name, completed_taps and every section (names in
# std::map order: bytewise), with u64 lengths before every name and value; values in memory order.
FNV_OFF, FNV_PRIME, MASK = 14695981039346656037, 1099511628211, (1 << 64) - 1


class Fnv:
    def __init__(self):
        self.h = FNV_OFF

    def bytes(self, b):
        h = self.h
        for c in b:
            h ^= c
            h = (h * FNV_PRIME) & MASK
        self.h = h

    def u64(self, v):
        self.bytes(int(v).to_bytes(8, "little"))

    def text(self, s):
        self.u64(len(s))
        self.bytes(s)


def fnv1a(b):
    f = Fnv()
    f.bytes(b)
    return f.h


def decode_name(s):
    if s == "%-":
        return b""
    out, i = bytearray(), 0
    raw = s.encode()
    while i < len(raw):
        if raw[i:i + 1] == b"%":
            out.append(int(raw[i + 1:i + 3], 16))
            i += 3
        else:
            out.append(raw[i])
            i += 1
    return bytes(out)


def checkpoint_checksum(f, key_override=None):
    import numpy as np  # noqa: F401  (h5py needs it anyway)
    c = Fnv()
    c.text(b"tapdem-checkpoint")
    c.u64(int(f.attrs["completed_taps"]))

    def section(tag, group, elem):
        c.bytes(tag)
        g = f[group] if group in f else {}
        items = []
        for link in (g.keys() if g else []):
            name = decode_name(link)
            if group == "strings" and name == b"key" and key_override is not None:
                data = key_override
            else:
                arr = g[link][()]
                data = arr.astype(elem).tobytes() if hasattr(arr, "astype") else bytes(arr)
            items.append((name, data))
        items.sort(key=lambda t: t[0])
        c.u64(len(items))
        for name, data in items:
            c.text(name)
            size = {"<f8": 8, "<i8": 8, "u1": 1}[elem]
            c.u64(len(data) // size)
            c.bytes(data)

    section(b"R", "engine/reals", "<f8")
    section(b"I", "engine/ints", "<i8")
    section(b"r", "reals", "<f8")
    section(b"i", "ints", "<i8")
    section(b"s", "strings", "u1")
    return c.h


def rekey(src, dstdir, device, use_device):
    """Copy a cache entry under the key of another run: cmd_bench.cpp's cache_key holds a line
    'device host|gpu' (where the engine would run) and the effective scene, whose [engine] table
    holds 'use_device = true|false' (false under --device host)."""
    import shutil
    try:
        import h5py
        import numpy as np
    except ImportError as e:
        sys.exit("gpu_check_table.py rekey: needs h5py and numpy (/usr/bin/python3 on the build machine): %s" % e)
    with h5py.File(src, "r") as f:
        key = bytes(f["strings/key"][()].tobytes())
        stored = int(f.attrs["checksum"])
        mine = checkpoint_checksum(f)
    if mine != stored:
        sys.exit("rekey: %s: my checksum %d != stored %d: host/checkpoint.cpp's format changed; "
                 "update gpu_check_table.py" % (src, mine, stored))
    text = key.decode("utf-8", "surrogateescape")
    pats = ((r"\ndevice (host|gpu)\n", "\ndevice %s\n" % device),
            (r"\nuse_device = (true|false)\n", "\nuse_device = %s\n" % use_device))
    for pat, rep in pats:
        if len(re.findall(pat, text)) != 1:
            sys.exit("rekey: %s: the key has not exactly one match of %r (cmd_bench.cpp's cache_key or the "
                     "scene's TOML changed?)" % (src, pat))
        text = re.sub(pat, rep, text)
    newkey = text.encode("utf-8", "surrogateescape")
    dst = os.path.join(dstdir, "pile-%016x.h5" % fnv1a(newkey))
    if os.path.abspath(dst) == os.path.abspath(src):
        print(dst)
        return
    tmp = dst + ".tmp"
    shutil.copyfile(src, tmp)
    with h5py.File(tmp, "r+") as f:
        del f["strings/key"]
        f["strings"].create_dataset("key", data=np.frombuffer(newkey, dtype=np.uint8))
        f.attrs.create("checksum", checkpoint_checksum(f), dtype="<u8")
    with h5py.File(tmp, "r") as f:  # read back: what tapdem will verify
        if checkpoint_checksum(f) != int(f.attrs["checksum"]):
            sys.exit("rekey: %s: checksum does not verify after rewriting" % tmp)
    os.replace(tmp, dst)
    print(dst)


# ---- result parsing -------------------------------------------------------------------------
def load_json(path):
    """The last line of a file that parses as a JSON object (bench prints one), or None."""
    try:
        with open(path) as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                pass
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def field(obj, dotted):
    for k in dotted.split("."):
        if not isinstance(obj, dict) or k not in obj:
            return None
        obj = obj[k]
    return obj


def gtest_counts(path):
    """(passed, failed, total, complete) from --gtest_output=json, else from the text log next to
    it (a run killed by its time limit writes no JSON: count its OK / FAILED lines)."""
    j = load_json(path)
    if isinstance(j, dict) and "tests" in j:
        total = int(j.get("tests", 0)) - int(j.get("disabled", 0))
        failed = int(j.get("failures", 0)) + int(j.get("errors", 0))
        return total - failed, failed, total, True
    log = re.sub(r"\.json$", ".log", path)
    try:
        text = open(log, errors="replace").read()
    except OSError:
        return None
    ok = len(re.findall(r"^\[       OK \] ", text, re.M))
    bad = len(re.findall(r"^\[  FAILED  \] \S+\.\S+ \(", text, re.M))
    m_total = re.search(r"^\[==========\] Running (\d+) tests?", text, re.M)
    if not m_total and ok + bad == 0:
        return None
    total = int(m_total.group(1)) if m_total else ok + bad
    return ok, bad, total, bool(re.search(r"^\[==========\] \d+ tests? from .* ran", text, re.M))


def gomp_summary(log, out):
    pat = re.compile(r"kernel (\S+): launch \[\(teams: (\d+)\), (\d+), (\d+)\] \[\(lanes: (\d+)\), \(threads: (\d+)\), (\d+)\]")
    seen, order = {}, []
    try:
        with open(log, errors="replace") as fh:
            for line in fh:
                m = pat.search(line)
                if not m:
                    continue
                k = (m.group(1), int(m.group(2)), int(m.group(5)), int(m.group(6)))
                if k not in seen:
                    seen[k] = 0
                    order.append(k)
                seen[k] += 1
    except OSError:
        pass
    with open(out, "w") as fh:
        fh.write("# kernel  teams  lanes  threads  launches (GOMP_DEBUG=1, one bench step plus set-up)\n")
        for k in order:
            fh.write("%s  %d  %d  %d  %d\n" % (k + (seen[k],)))
    print(len(order), sum(seen.values()))


def compare(hpath, dpath, opath, first):
    h, d = load_json(hpath), load_json(dpath)
    res = {"host_json": hpath, "device_json": dpath, "first": first}
    if not h or not d:
        res["error"] = "missing or unreadable JSON: " + ", ".join(p for p, j in ((hpath, h), (dpath, d)) if not j)
    else:
        th, td = field(h, "tap.ke_trace") or [], field(d, "tap.ke_trace") or []
        n = min(len(th), len(td))
        res.update(samples_host=len(th), samples_device=len(td), device_run=d.get("device"), host_run=h.get("device"))
        # Same starting pile? Both loaded from the cache, with the same pour record and phi.
        res["same_pile"] = bool(h.get("cached") and d.get("cached") and h.get("pour") == d.get("pour")
                                and h.get("phi_after_pour") == d.get("phi_after_pour"))

        def rel(a, b):
            ka, kb = a[1] + a[2], b[1] + b[2]
            den = max(abs(ka), abs(kb))
            return abs(ka - kb) / den if den > 0 else 0.0

        def tdiff(a, b):
            return abs(a[0] - b[0])

        diffs = [rel(th[k], td[k]) for k in range(n)]
        res["time_mismatch"] = max([tdiff(th[k], td[k]) for k in range(n)] or [0.0])
        res["ke_rel_first"] = max(diffs[:first]) if diffs else None
        res["ke_rel_all"] = max(diffs) if diffs else None
        # Where divergence sets in: the first sample above 1e-6 relative.
        res["first_sample_above_1e-6"] = next((k for k, v in enumerate(diffs) if v > 1e-6), None)
        res["first_sample_differing"] = next((k for k, v in enumerate(diffs) if v > 0), None)
        ph, pd = field(h, "tap.phi_after_tap"), field(d, "tap.phi_after_tap")
        res["phi_host"], res["phi_device"] = ph, pd
        res["dphi"] = abs(ph - pd) if isinstance(ph, (int, float)) and isinstance(pd, (int, float)) else None
        res["ok_first"] = res["ke_rel_first"] is not None and res["ke_rel_first"] < 1e-6
        res["ok_phi"] = res["dphi"] is not None and res["dphi"] < 0.01
    with open(opath, "w") as fh:
        json.dump(res, fh, indent=1)
    print(json.dumps({k: res.get(k) for k in ("ke_rel_first", "ke_rel_all", "dphi", "same_pile", "error")}))


# ---- the table ------------------------------------------------------------------------------
def read_stages(outdir):
    st = {}
    try:
        with open(os.path.join(outdir, "stages.tsv")) as fh:
            for line in fh:
                p = line.rstrip("\n").split("\t")
                if len(p) >= 4:
                    st[p[0]] = {"status": p[1], "rc": p[2], "seconds": p[3], "note": p[4] if len(p) > 4 else ""}
    except OSError:
        pass
    return st


def read_env(path):
    env = {}
    try:
        with open(path) as fh:
            for line in fh:
                if "=" in line and not line.startswith("#"):
                    k, v = line.rstrip("\n").split("=", 1)
                    env[k] = v.strip("'\"")
    except OSError:
        pass
    return env


def fmt(v, spec="%.3g"):
    return "n/a" if v is None else spec % v


def table(outdir):
    info = read_env(os.path.join(outdir, "run-info.env"))
    st = read_stages(outdir)
    P = lambda name: os.path.join(outdir, name)  # noqa: E731
    try:
        bpps = float(info.get("BYTES_PER_PS") or DEFAULT_BYTES)
    except ValueError:
        bpps = DEFAULT_BYTES
    bpps_src = info.get("BYTES_PER_PS_SOURCE", "default")
    bound = H100_BW / bpps
    summary = {"mode": info.get("MODE"), "bytes_per_particle_step": bpps, "bytes_source": bpps_src,
               "bandwidth_bound_ps": bound, "target_ps": TARGET_PS}
    rows = []

    def stage_note(name):
        s = st.get(name)
        if not s:
            return "not run"
        if s["status"] == "ok":
            return ""
        return "%s (rc %s after %s s)%s" % (s["status"], s["rc"], s["seconds"], (": " + s["note"]) if s["note"] else "")

    # device
    dev = load_json(P("a-device.json"))
    gpu_names = info.get("GPU_NAMES", "")
    bench_dev = dev.get("device") if dev else None
    if bench_dev == "gpu":
        device = "GPU: %s" % (gpu_names or "present (nvidia-smi absent)")
    elif gpu_names:
        device = "GPU present (%s) but tapdem ran on the HOST: offload NOT working" % gpu_names
    elif bench_dev == "host":
        device = "none (host fallback)"
    else:
        device = "unknown (device check failed)"
    summary["device"], summary["bench_device"] = device, bench_dev
    launches = info.get("GOMP_LAUNCHES", "")
    rows.append(("device", device))
    if launches and not launches.startswith("0 "):
        geo = []
        try:  # the distinct launch shapes, e.g. "teams 528 x threads 8"
            for line in open(P("a-gomp-launches.txt")):
                if not line.startswith("#") and line.strip():
                    k, teams, lanes, threads, n = line.split()
                    geo.append("%sx%s" % (teams, threads))
        except (OSError, ValueError):
            pass
        shapes = sorted(set(geo), key=geo.index)
        rows.append(("GOMP_DEBUG launches", "%s; teams x threads: %s (a-gomp-launches.txt)" % (
            launches, ", ".join(shapes[:6]) + (" ..." if len(shapes) > 6 else ""))))
    elif bench_dev == "gpu":
        rows.append(("GOMP_DEBUG launches", "none logged: see a-gomp-debug-head.log"))
    else:
        rows.append(("GOMP_DEBUG launches", "none (no device: the nvptx plugin finds no libcuda and logs nothing)"))
    rep = load_json(P("ptx-report.json"))
    if rep:  # the build machine's ptxas/nvlink figures: what the launches above should show
        regs = sorted({k["regs"] for k in rep.get("kernels", {}).values()})
        rows.append(("predicted launch (%s)" % rep.get("arch"),
                     "%s registers a thread: %s warps an SM, %s team(s) of 8 warps an SM "
                     "(ptx-report.txt)" % ("/".join(map(str, regs)), rep.get("warps_per_sm"),
                                           rep.get("teams_per_sm"))))
        summary["ptx_report"] = {"regs": regs, "warps_per_sm": rep.get("warps_per_sm"),
                                 "teams_per_sm": rep.get("teams_per_sm")}
    # tests
    for name, label in (("b-test_kernels", "test_kernels"), ("b-test_engine", "test_host Impact/Engine subset"),
                        ("b-test_batch", "test_host Batch")):
        c = gtest_counts(P(name + ".json"))
        note = stage_note(name)
        if c:
            txt = "%d passed, %d failed of %d" % c[:3]
            if not c[3]:
                txt += " (incomplete: %d not run)" % (c[2] - c[0] - c[1])
            summary[name] = {"passed": c[0], "failed": c[1], "total": c[2], "complete": c[3]}
        else:
            txt = "no result"
        filt = info.get(name.upper().replace("-", "_") + "_FILTER")
        rows.append((label, txt + ("  [" + note + "]" if note else "") + ("  filter " + filt if filt else "")))
    # agreement
    ag = load_json(P("c-agreement.json")) or {}
    note = stage_note("c-agreement")
    if ag and "error" not in ag:
        first = ag.get("first", 10)
        same = "same cached pile" if ag.get("same_pile") else "DIFFERENT piles (early figures meaningless)"
        rows.append(("agreement runs", "host run on %s, 'auto' run on %s, %s" % (ag.get("host_run"), ag.get("device_run"), same)))
        rows.append(("KE rel diff, first %d samples" % first,
                     "%s  (want < 1e-6: %s)" % (fmt(ag.get("ke_rel_first")), "ok" if ag.get("ok_first") else "NO")))
        above = ag.get("first_sample_above_1e-6")
        rows.append(("KE rel diff, whole tap", "%s  over %s samples (chaos: large late is expected); %s"
                     % (fmt(ag.get("ke_rel_all")), min(ag.get("samples_host", 0), ag.get("samples_device", 0)),
                        "never above 1e-6" if above is None else "first above 1e-6 at sample %d" % above)))
        rows.append(("phi after tap host / auto", "%s / %s, |dphi| %s  (want < 0.01: %s)" % (
            fmt(ag.get("phi_host"), "%.5f"), fmt(ag.get("phi_device"), "%.5f"), fmt(ag.get("dphi"), "%.2g"),
            "ok" if ag.get("ok_phi") else "NO")))
        summary["agreement"] = ag
    else:
        rows.append(("agreement", "no result" + (": " + ag["error"] if ag.get("error") else "") + ("  [" + note + "]" if note else "")))
    # exact agreement: the device's 25 ms with the JIT at -O0 against the first samples of the
    # host's whole tap (c-host), so nothing may differ
    ex = load_json(P("c-exact.json")) or {}
    if ex and "error" not in ex:
        n = ex.get("samples_device", 0)
        same = ex.get("same_pile") and 0 < n <= ex.get("samples_host", 0)
        exact = same and ex.get("ke_rel_all") == 0 and ex.get("time_mismatch") == 0
        if exact:
            txt = "identical: the first %d KE samples, host on %s, 'auto' on %s" % (n, ex.get("host_run"), ex.get("device_run"))
        else:
            txt = "NOT identical: first KE difference at sample %s, max rel diff %s over %d samples%s" % (
                ex.get("first_sample_differing"), fmt(ex.get("ke_rel_all")), n,
                "" if same else " (different piles, or more samples than the host's tap)")
        rows.append(("exact, JIT -O0, 25 ms", txt + ("  [" + stage_note("c-exact-device") + "]" if stage_note("c-exact-device") else "")))
        summary["exact"] = dict(ex, identical=bool(exact))
    else:
        rows.append(("exact, JIT -O0, 25 ms", "no result" + (": " + ex["error"] if ex.get("error") else "")))
    # benchmarks
    summary["bench"] = {}
    for name, label in (("d-single", "bench single"), ("d-batched", "bench batched")):
        j = load_json(P(name + ".json"))
        note = stage_note(name)
        if j and j.get("particle_steps_per_s") is not None:
            ps = j["particle_steps_per_s"]
            piles = j.get("piles", 1) or 1
            pour = j.get("pour") or {}
            if j.get("cached"):
                pile = "pile from the cache"
            else:
                pile = "pile poured in this run: %.3g s simulated (cap %s s) in %.0f s wall, %s" % (
                    pour.get("time_s") or 0, field(pour, "settle.max_time"), pour.get("wall_s") or 0,
                    "settled" if pour.get("settled") else "NOT settled")
            txt = "%.3g PS/s on %s, %d steps; %.3g of the 2e9 target, %.3g of the bound; %s" % (
                ps, j.get("device"), j.get("steps", 0), ps / TARGET_PS, ps / bound, pile)
            rows.append(("%s (%d x %d)" % (label, piles, j.get("n_particles", 0) // piles),
                         txt + ("  [" + note + "]" if note else "")))
            summary["bench"][name] = {"particle_steps_per_s": ps, "n_particles": j.get("n_particles"),
                                      "piles": piles, "steps": j.get("steps"), "device": j.get("device"),
                                      "fraction_of_target": ps / TARGET_PS, "fraction_of_bound": ps / bound,
                                      "cached": j.get("cached"), "pour_wall_s": pour.get("wall_s")}
        else:
            rows.append((label, "no result" + ("  [" + note + "]" if note else "")))
    # what simd gains: the single pile with the device loops one iteration a warp
    nj, sj = load_json(P("d-nosimd.json")), summary["bench"].get("d-single")
    if nj and nj.get("particle_steps_per_s") and sj:
        ratio = sj["particle_steps_per_s"] / nj["particle_steps_per_s"]
        rows.append(("bench single without simd", "%.3g PS/s on %s, %d steps: simd gains %.3g x" % (
            nj["particle_steps_per_s"], nj.get("device"), nj.get("steps", 0), ratio)))
        summary["bench"]["d-nosimd"] = {"particle_steps_per_s": nj["particle_steps_per_s"], "simd_gain": ratio}
    elif os.path.exists(P("d-nosimd.err")) or stage_note("d-nosimd") != "not run":
        rows.append(("bench single without simd", "no result  [" + stage_note("d-nosimd") + "]"))
    if info.get("BENCH_PILE"):
        rows.append(("bench pile", info["BENCH_PILE"] + "; " + info.get("BENCH_ARGS", "")))
    rows.append(("bandwidth bound", "%.3g PS/s = 3.35e12 B/s / %g B per particle-step (%s)" % (bound, bpps, bpps_src)))
    rows.append(("wall time", "%s s in all (budget %s s)" % (info.get("TOTAL_S", "?"), info.get("BUDGET_S", "?"))))

    w = max(len(r[0]) for r in rows)
    lines = ["== tools/gpu-check %s summary ==" % info.get("MODE", "")]
    lines += ["%-*s  %s" % (w, a, b) for a, b in rows]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    with open(P("table.txt"), "w") as fh:
        fh.write(text)
    with open(P("summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)


def main(argv):
    if len(argv) < 2:
        sys.exit(__doc__)
    cmd, a = argv[1], argv[2:]
    if cmd == "rekey":
        src, dst = a[0], a[1]
        device = a[a.index("--device") + 1] if "--device" in a else "gpu"
        use = a[a.index("--use-device") + 1] if "--use-device" in a else "true"
        if device not in ("host", "gpu") or use not in ("true", "false"):
            sys.exit("rekey: --device host|gpu, --use-device true|false")
        rekey(src, dst, device, use)
    elif cmd == "cachefile":
        j = load_json(a[0])
        print((j or {}).get("cache_file") or "")
    elif cmd == "field":
        v = field(load_json(a[0]) or {}, a[1])
        print("" if v is None else v)
    elif cmd == "pourrate":  # particle-steps/s of a bench JSON's pour
        j = load_json(a[0]) or {}
        pr = j.get("pour") or {}
        if pr.get("wall_s") and pr.get("steps") and j.get("n_particles"):
            print("%.6g" % (pr["steps"] * j["n_particles"] / pr["wall_s"]))
    elif cmd == "gtest":
        c = gtest_counts(a[0])
        print("%d %d %d" % c[:3] if c else "")
    elif cmd == "gomp":
        gomp_summary(a[0], a[1])
    elif cmd == "compare":
        first = int(a[a.index("--first") + 1]) if "--first" in a else 10
        compare(a[0], a[1], a[2], first)
    elif cmd == "table":
        table(a[0])
    else:
        sys.exit("unknown command %s\n%s" % (cmd, __doc__))


if __name__ == "__main__":
    main(sys.argv)

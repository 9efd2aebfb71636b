#!/usr/bin/env python3
# The figures of Gago & Boettcher (Figs. 1-5) drawn from a tapdem analysis.h5, as PNG and PDF, with
# index.md. Self-contained (h5py, numpy, matplotlib); `tapdem report` runs it. Layout: docs/analysis.md.
"""Usage: tapdem_report.py --analysis analysis.h5 --out DIR [--group /points/pNNNN] [--quiet]"""

import argparse
import math
import os
import sys
import traceback

import numpy as np
import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import gridspec  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

# The paper's highlighted layers are numbered 1..15 from the bottom; other layer counts map them
# proportionally so "bottom, middle, top" keeps its meaning.
PAPER_LAYERS = 15
COLOURS = {2: "tab:red", 3: "tab:orange", 5: "tab:purple", 8: "tab:blue", 14: "tab:green"}
CONT_MARKERS = ["o", "^", "s", "D", "v", "P"]
CONT_COLOURS = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:cyan"]
GREY = "0.72"

plt.rcParams.update({
    "font.size": 10, "axes.labelsize": 11, "axes.titlesize": 11, "legend.fontsize": 8,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "savefig.dpi": 150, "figure.dpi": 100,
    "errorbar.capsize": 1.5, "pdf.fonttype": 42,
})

LABEL_GAMMA = r"tap intensity $\Gamma = A\omega^2/g$"
LABEL_PHI = r"packing fraction $\phi$"
LABEL_DPHI = r"$\Delta\phi$ (std. of $\phi$ over kept taps)"
LABEL_EEFF = r"$E_{\rm eff}$ ($m g d$)"
LABEL_ETILDE = r"$\tilde E = (E_{\rm eff}-E_c)/z$ ($m g d$ / m)"


# ------------------------------------------------------------------ reading

def _s(v):
    return v.decode() if isinstance(v, bytes) else v


def _attrs(obj):
    return {k: _s(v) for k, v in obj.attrs.items()}


def _group(g):
    d = {k: g[k][()] for k in g if isinstance(g[k], h5py.Dataset)}
    d.update(_attrs(g))
    if "collapse" in g:
        d["collapse"] = _group(g["collapse"])
    return d


def load(path, group="/"):
    a = {}
    with h5py.File(path, "r") as fh:
        if group not in fh:
            raise SystemExit(f"tapdem_report: {path}: has no group {group}")
        f = fh[group]  # a sweep's aggregate.h5 holds one analysis per point, /points/pNNNN
        if _s(f.attrs.get("format", "")) != "tapdem-analysis":
            raise SystemExit(f"tapdem_report: {path}: not a tapdem analysis file")
        a["attrs"] = _attrs(f)
        a["z_low"] = f["layers/z_low"][()]
        a["z_high"] = f["layers/z_high"][()]
        a["z_centre"] = f["layers/z_centre"][()]
        a["L"] = len(a["z_low"])
        a["branches"] = []
        for kind in ("stepwise", "fixed"):
            if kind not in f:
                continue
            for leg in f[kind]:
                g = f[kind][leg]
                subs = [g] if kind == "fixed" else [g[d] for d in g]
                for sub in subs:
                    b = _group(sub)
                    b["leg"], b["kind"] = leg, kind
                    b["path"] = sub.name
                    a["branches"].append(b)
        a["continuous"] = []
        if "continuous" in f:
            for leg in f["continuous"]:
                c = _group(f["continuous"][leg])
                c["leg"] = leg
                a["continuous"].append(c)
        a["continuous"].sort(key=lambda c: -float(c.get("rate_gamma_per_tap", 0)))
        a["collapse"] = _group(f["collapse"]) if "collapse" in f else {}
        a["kink"] = _group(f["kink"]) if "kink" in f else {}
        a["traces"] = [_group(f["traces"][k]) for k in sorted(f["traces"])] if "traces" in f else []
        a["snapshot"] = {}
        if "snapshot" in f:
            for k in f["snapshot"]:
                a["snapshot"][k] = _group(f["snapshot"][k])
    for tr in a["traces"]:
        tr.setdefault("ke_trans_mgd", tr.get("ke_mgd"))  # files before ke_trans_mgd was stored
    a["primary"] = int(a["attrs"].get("primary_trace", -1))
    return a


# ------------------------------------------------------------------ helpers

def paper_layers(paper, L):
    """The run's 1-based layer numbers standing for the paper's `paper` layers (of 15)."""
    out = []
    for p in paper:
        k = p if L == PAPER_LAYERS else min(L, max(1, int(round(p * L / PAPER_LAYERS))))
        if 1 <= k <= L and k not in [o[0] for o in out]:
            out.append((k, COLOURS.get(p, "k")))
    return out


def layer_label(a, k):
    return f"layer {k} (z = {1e3 * a['z_centre'][k - 1]:.3g} mm)"


def no_data(ax, msg="no data"):
    if not ax.has_data():  # empty axes: ticks would suggest a scale that means nothing
        ax.set_xticks([])
        ax.set_yticks([])
    ax.text(0.5, 0.5, msg, transform=ax.transAxes, ha="center", va="center", fontsize=10,
            color="0.35", bbox=dict(boxstyle="round", fc="white", ec="0.7"), wrap=True)


def finite(*arrs):
    m = np.ones(len(arrs[0]), dtype=bool)
    for x in arrs:
        m &= np.isfinite(np.asarray(x, dtype=float))
    return m


def col(m, k):
    """Column k-1 (1-based layer k) of a [rows x layers] array; empty when absent."""
    m = np.asarray(m, dtype=float)
    if m.ndim != 2 or m.shape[1] < k:
        return np.full(m.shape[0] if m.ndim else 0, np.nan)
    return m[:, k - 1]


def errbar(ax, x, y, e, **kw):
    x, y = np.asarray(x, float), np.asarray(y, float)
    e = None if e is None else np.asarray(e, float)
    m = finite(x, y)
    if not m.any():
        return False
    ee = None
    if e is not None:
        ee = np.where(np.isfinite(e[m]), e[m], 0.0)
        if not ee.any():
            ee = None
    ax.errorbar(x[m], y[m], yerr=ee, **kw)
    return True


def stepwise_branches(a):
    return [b for b in a["branches"] if b["kind"] == "stepwise"]


def collapse_branch(a):
    src = a["attrs"].get("collapse_source", "")
    for b in a["branches"]:
        if b["path"] == src:
            return b
    st = stepwise_branches(a)
    return st[0] if st else None


def branch_name(b):
    leg = "" if b["leg"] == "stepwise" else f" {b['leg']}"
    return f"stepwise{leg}, {b.get('direction', '')}"


def branch_style(b):
    if b.get("direction") == "increasing":
        return dict(marker="o", mfc="none", ls="none", color="k", ms=5, label=branch_name(b))
    return dict(marker="x", ls="none", color="k", ms=5, label=branch_name(b))


def cont_style(i, c, colour=None):
    return dict(marker=CONT_MARKERS[i % len(CONT_MARKERS)], ms=3.5, ls="none",
                color=colour or CONT_COLOURS[i % len(CONT_COLOURS)], mfc="none", mew=0.8,
                label=fr"continuous {c['leg']} ($|\Delta\Gamma|$ = {float(c.get('rate_gamma_per_tap', np.nan)):.3g} per tap)")


def right_slope(x, y, x_peak):
    """Range from the peak to where y first falls half-way to its level at large x."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    m = finite(x, y)
    x, y = x[m], y[m]
    if len(x) < 3 or not np.isfinite(x_peak):
        return None
    o = np.argsort(x)
    x, y = x[o], y[o]
    right = x > x_peak
    if right.sum() < 2:
        return None
    y_peak = np.interp(x_peak, x, y)
    xr, yr = x[right], y[right]
    top = yr[xr >= np.quantile(xr, 0.75)]
    level = 0.5 * (y_peak + np.median(top))
    below = np.nonzero(yr <= level)[0]
    if len(below) == 0:
        return None
    return (x_peak, xr[below[0]])


def shared_legend(fig, axes, ncol=4, y=1.0):
    """One legend for the figure, above the panels: per-panel legends would hide data."""
    seen = {}
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab and not lab.startswith("_") and lab not in seen:
                seen[lab] = h
    if seen:
        fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", bbox_to_anchor=(0.5, y),
                   ncol=min(ncol, len(seen)), frameon=False, fontsize=9)


def log_ticks(axis):
    """Label 1-2-5 ticks on a log axis that spans less than a few decades (default shows one label)."""
    from matplotlib.ticker import LogLocator, FuncFormatter, NullFormatter
    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def panel_letter(ax, letter):
    ax.set_title(f"({letter})", loc="left", fontweight="bold", fontsize=11)


def save(fig, out, name, made):
    for ext in ("png", "pdf"):
        fig.savefig(os.path.join(out, f"{name}.{ext}"), bbox_inches="tight")
    plt.close(fig)
    made.append(name)


def solid_line(a, gmin, gmax):
    """(A ω)² / (2 g d) against Γ: Γ² g / (2 ω² d)."""
    g = np.linspace(gmin, gmax, 200)
    w, grav, d = (float(a["attrs"][k]) for k in ("omega", "gravity", "mean_diameter"))
    return g, g * g * grav / (2 * w * w * d)


# ------------------------------------------------------------------ figure 1

def fig_setup(a, out, made, notes):
    snap = a["snapshot"].get("before")
    after = a["snapshot"].get("after")
    tr = a["traces"][a["primary"]] if 0 <= a["primary"] < len(a["traces"]) else None
    L = a["L"]
    times = []
    if tr is not None and len(tr["t"]) > 2:
        t = tr["t"]
        fp = np.nanmedian(tr["first_peak_time"]) if np.isfinite(tr["first_peak_time"]).any() else t[len(t) // 4]
        ee = np.nanmax(tr["e_eff_time"]) if np.isfinite(tr["e_eff_time"]).any() else t[len(t) // 2]
        times = [t[0], fp, 0.5 * (fp + ee), ee, t[-1]]
    n_panels = max(1, len(times)) + (1 if after is not None else 0)
    # Snapshot panels are drawn to scale, so the row height follows the pile's height / width.
    if snap is not None:
        R0 = float(snap.get("container_radius", 0)) or float(np.max(np.hypot(snap["x"], snap["y"])))
        aspect = max(float(np.max(snap["z"])) * 1.04, float(np.max(a["z_high"])) if L else 0) / (2.1 * R0)
    else:
        aspect = 2.0
    row_h = float(np.clip(1.9 * aspect, 1.6, 9.0))
    fig = plt.figure(figsize=(2.1 * n_panels + 2.6, row_h + 3.4))
    # Rows: snapshots, spacer (x labels), colour bar, spacer (its label), container motion.
    gs = gridspec.GridSpec(5, n_panels + 1, height_ratios=[row_h, 0.55, 0.12, 0.6, 0.9],
                           width_ratios=[1] * n_panels + [1.15], hspace=0.0, wspace=0.12)
    d = float(a["attrs"].get("mean_diameter", 1e-3))
    grav = float(a["attrs"].get("gravity", 9.81))
    vmax = None
    if tr is not None:
        vmax = float(np.nanmax(np.sqrt(2 * grav * d * np.clip(tr["ke_trans_mgd"], 0, None)))) if tr["ke_trans_mgd"].size else None
    if not vmax or not np.isfinite(vmax) or vmax <= 0:
        vmax = float(np.nanmax(snap["speed"])) if snap is not None and np.isfinite(snap["speed"]).any() else 1.0
        vmax = vmax if vmax > 0 else 1.0
    sc = None
    axes = []
    if snap is None:
        ax = fig.add_subplot(gs[0, 0])
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("z (mm)")
        no_data(ax, "no kept frame\n(output.frames_every = 0)")
        axes.append(ax)
    else:
        R = float(snap.get("container_radius", 0)) or float(np.max(np.hypot(snap["x"], snap["y"])))
        sl = np.abs(snap["y"]) < 1.5 * d
        if sl.sum() < 50:
            sl = np.ones(len(snap["x"]), dtype=bool)
        order = np.argsort(snap["y"][sl])[::-1]
        xs, zs = 1e3 * snap["x"][sl][order], 1e3 * snap["z"][sl][order]
        lay = snap["layer"][sl][order]
        ztop = max(float(np.max(zs)) * 1.04, 1e3 * float(np.max(a["z_high"])) if L else 0)
        panel_w_pt = 72 * fig.get_size_inches()[0] / (n_panels + 1.15)
        size = (panel_w_pt * 0.8 * 2 * float(np.mean(snap["radius"])) / (2 * R)) ** 2
        size = float(np.clip(size, 0.3, 40))
        panels = [(t_, "trace") for t_ in times] or [(None, "frame")]
        if after is not None:
            panels.append((None, "after"))
        for i, (t_, what) in enumerate(panels):
            ax = fig.add_subplot(gs[0, i], sharey=axes[0] if axes else None)
            axes.append(ax)
            if what == "trace":
                k = int(np.argmin(np.abs(tr["t"] - t_)))
                v_layer = np.sqrt(2 * grav * d * np.clip(tr["ke_trans_mgd"][k], 0, None))
                c = np.where(lay >= 0, v_layer[np.clip(lay, 0, max(L - 1, 0))] if L else np.nan, np.nan)
                title = f"t = {1e3 * tr['t'][k]:.1f} ms"
                x_, z_ = xs, zs
            elif what == "after":
                sl2 = np.abs(after["y"]) < 1.5 * d
                if sl2.sum() < 50:
                    sl2 = np.ones(len(after["x"]), dtype=bool)
                o2 = np.argsort(after["y"][sl2])[::-1]
                x_, z_ = 1e3 * after["x"][sl2][o2], 1e3 * after["z"][sl2][o2]
                c = after["speed"][sl2][o2]
                title = f"settled\n(after tap {int(after['tap'])})"
            else:
                x_, z_ = xs, zs
                c = snap["speed"][sl][order]
                title = f"settled frame\n(tap {int(snap['tap'])})"
            grey = ~np.isfinite(c)
            ax.scatter(x_[grey], z_[grey], s=size, c="0.85", edgecolors="none")
            sc = ax.scatter(x_[~grey], z_[~grey], s=size, c=c[~grey], cmap="bwr", vmin=0, vmax=vmax,
                            edgecolors="none")
            ax.set_xlim(-1e3 * R * 1.05, 1e3 * R * 1.05)
            ax.set_ylim(0, ztop)
            ax.set_aspect("equal", adjustable="box")
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("x (mm)")
            if i == 0:
                ax.set_ylabel("z (mm)")
            else:
                plt.setp(ax.get_yticklabels(), visible=False)
        if sc is not None:
            cb = fig.colorbar(sc, cax=fig.add_subplot(gs[2, :n_panels]), orientation="horizontal")
            cb.set_label("speed |v| (m/s): layer mean $\\sqrt{2 g d \\langle ke_{\\rm trans}\\rangle}$ during the tap, "
                         "per grain when settled; grey: grain in no layer")
        axes[0].text(0.0, 1.13 if times else 1.2, "(a)", transform=axes[0].transAxes, fontweight="bold")
    # The tap: the container's z_c = A sin(ω t) for one half period.
    axw = fig.add_subplot(gs[4, :n_panels])
    if tr is not None:
        w = float(a["attrs"]["omega"])
        A = float(tr["amplitude"])
        tt = np.linspace(tr["t"][0], tr["t"][-1], 600)
        zc = np.where(tt <= math.pi / w, A * np.sin(w * np.clip(tt, 0, None)), 0.0)
        axw.plot(1e3 * tt, 1e3 * zc, color="purple", lw=1.5)
        for t_ in times:
            axw.axvline(1e3 * t_, color="0.5", lw=0.8, ls=":")
        axw.text(0.99, 0.9, f"container motion, tap {int(tr['tap'])} (leg {tr.get('leg', '')}): "
                 f"Γ = {float(tr['gamma']):.3g}, A = {1e3 * A:.3g} mm; dotted: snapshot times",
                 transform=axw.transAxes, ha="right", va="top", fontsize=8)
        axw.set_ylim(-0.1e3 * A, 1.45e3 * A)
    else:
        no_data(axw, "no energy trace (output.trace_taps / trace_every)")
    axw.set_xlabel("time since the tap started (ms)")
    axw.set_ylabel("$z_c$ (mm)")
    # (b) the layer schematic.
    axs = fig.add_subplot(gs[:, n_panels])
    R = float(a["attrs"].get("container_radius", 0)) or (float(snap["container_radius"]) if snap is not None else 0)
    band = float(a["attrs"].get("wall_band", 0))
    if L == 0 or R <= 0:
        no_data(axs, "no layers\n(analysis.layers = 0)")
    else:
        top = 1e3 * float(np.max(a["z_high"])) * 1.12
        axs.add_patch(Rectangle((-1e3 * R, 0), 2e3 * R, top, fill=False, lw=1.5, ec="k"))
        hl = dict(paper_layers([2, 8, 14], L))
        for k in range(1, L + 1):
            lo, hi = 1e3 * a["z_low"][k - 1], 1e3 * a["z_high"][k - 1]
            fc = hl.get(k, "0.93" if k % 2 else "0.82")
            axs.add_patch(Rectangle((-1e3 * (R - band), lo), 2e3 * (R - band), hi - lo, fc=fc, ec="0.5", lw=0.4,
                                    alpha=0.9 if k in hl else 1.0))
            if k in hl or L <= 15 or k % max(1, L // 10) == 0:
                axs.text(1e3 * R * 1.08, 0.5 * (lo + hi), str(k), va="center", fontsize=7 if L > 8 else 9,
                         color=hl.get(k, "0.3"), fontweight="bold" if k in hl else "normal")
        axs.set_xlim(-1e3 * R * 1.1, 1e3 * R * 1.45)
        axs.set_ylim(0, top)
        axs.set_aspect("equal", adjustable="box")
        axs.set_xlabel("x (mm)")
        axs.set_ylabel("z (mm)")
        axs.yaxis.set_label_position("right")
        axs.yaxis.tick_right()
        axs.set_title(f"(b) {L} layers,\nhighlighted {', '.join(str(k) for k in hl)}", fontsize=9)
    save(fig, out, "fig1_setup", made)
    if snap is not None and snap.get("relation") not in ("before",):
        notes.append(f"Fig. 1: positions from the settled frame of tap {int(snap['tap'])} "
                     f"({snap.get('relation')} the traced tap), the pre-tap frame was not kept.")


# ------------------------------------------------------------------ figure 2

def fig_layers_gamma(a, out, made, notes):
    L = a["L"]
    hl = paper_layers([2, 8, 14], L) if L else []
    n = max(1, len(hl))
    fig, axes = plt.subplots(2, n, figsize=(4.6 * n, 7.6), squeeze=False)
    st = stepwise_branches(a)
    conts = a["continuous"]
    all_g = np.concatenate([np.asarray(b["gamma"], float) for b in st] +
                           [np.asarray(c["gamma"], float) for c in conts] + [np.array([])])
    want_inset = all_g.size and np.nanmax(all_g) > 4.5 and np.nanmin(all_g) < 4
    dec = next((b for b in st if b.get("direction") == "decreasing"), st[0] if st else None)
    letters = "abcdefghijkl"
    for j in range(n):
        axp, axd = axes[0, j], axes[1, j]
        panel_letter(axp, letters[j])
        panel_letter(axd, letters[n + j])
        for ax, lab in ((axp, LABEL_PHI), (axd, LABEL_DPHI)):
            ax.set_xlabel(LABEL_GAMMA)
            ax.set_ylabel(lab)
        if not hl:
            no_data(axp, "no layers")
            no_data(axd, "no layers")
            continue
        k, colour = hl[j]
        axp.set_title(layer_label(a, k), color=colour)
        drew_p = drew_d = False
        for i, c in enumerate(conts):
            drew_p |= errbar(axp, c["gamma"], col(c["phi"], k), col(c["phi_sem"], k), **cont_style(i, c))
        for b in st:
            drew_p |= errbar(axp, b["gamma"], col(b["phi"], k), col(b["phi_sem"], k), **branch_style(b))
            drew_d |= errbar(axd, b["gamma"], col(b["delta_phi"], k), col(b["delta_phi_sem"], k), **branch_style(b))
        # The right slope of this layer's Δφ peak: where the continuous branches split.
        if dec is not None and "collapse" in dec:
            gp = dec["collapse"].get("gamma_peak", np.array([]))
            rs = right_slope(dec["gamma"], col(dec["delta_phi"], k), gp[k - 1] if len(gp) >= k else np.nan)
            if rs:
                for ax in (axp, axd):
                    ax.axvspan(*rs, color="tab:blue", alpha=0.12, lw=0, label="right slope of the Δφ peak")
        if not drew_p:
            no_data(axp)
        elif want_inset:
            ins = axp.inset_axes([0.56, 0.56, 0.41, 0.4])
            for i, c in enumerate(conts):
                g = np.asarray(c["gamma"], float)
                m = g < 4
                errbar(ins, g[m], col(c["phi"], k)[m], col(c["phi_sem"], k)[m],
                       **{**cont_style(i, c), "ms": 2.5, "label": None})
            for b in st:
                g = np.asarray(b["gamma"], float)
                m = g < 4
                errbar(ins, g[m], col(b["phi"], k)[m], col(b["phi_sem"], k)[m],
                       **{**branch_style(b), "ms": 3.5, "label": None})
            ins.set_xlim(right=4)
            ins.tick_params(labelsize=7)
            ins.text(0.03, 0.05, r"$\Gamma < 4$", transform=ins.transAxes, fontsize=8)
        if not drew_d:
            no_data(axd, "no Δφ: a step needs ≥ 2 kept taps\n(taps_per_step − discard ≥ 2)")
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    shared_legend(fig, axes, ncol=3, y=0.93)
    if not conts:
        notes.append("Fig. 2: no continuous leg in these runs; only the stepwise protocol is shown.")
    save(fig, out, "fig2_layers_gamma", made)


# ------------------------------------------------------------------ figure 3

def fig_energy(a, out, made, notes):
    L = a["L"]
    fig = plt.figure(figsize=(16, 7.2))
    gs = gridspec.GridSpec(2, 3, height_ratios=[2.2, 1], hspace=0.42, wspace=0.28)
    ax1 = fig.add_subplot(gs[:, 0])
    ax2, ax2z = fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])
    ax3, ax3l = fig.add_subplot(gs[0, 2]), fig.add_subplot(gs[1, 2])
    hl = dict(paper_layers([2, 8, 14], L)) if L else {}
    tr = a["traces"][a["primary"]] if 0 <= a["primary"] < len(a["traces"]) else None
    for ax in (ax1, ax2, ax2z):
        ax.set_xlabel("time since the tap started (s)")
    ax1.set_ylabel(r"mean kinetic energy $\langle ke\rangle$ ($m g d$ per grain)")
    ax2.set_ylabel("power $P$ ($m g d$ / s per grain)")
    ax2z.set_ylabel("$P$ ($m g d$ / s)")
    panel_letter(ax1, "a")
    panel_letter(ax2, "b")
    panel_letter(ax3, "c")
    if tr is None or L == 0:
        for ax in (ax1, ax2, ax2z):
            no_data(ax, "no energy trace (output.trace_taps / trace_every)")
    else:
        t = tr["t"]
        ke, pw = tr["ke_mgd"], tr["power"]
        for k in range(1, L + 1):
            c = hl.get(k)
            kw = dict(color=c, lw=1.4, zorder=3, label=layer_label(a, k)) if c else dict(color=GREY, lw=0.7, zorder=1)
            ax1.plot(t, ke[:, k - 1], **kw)
            ax2.plot(t, pw[:, k - 1], **kw)
        ax1.plot([], [], color=GREY, lw=0.7, label="other layers")
        m = np.isfinite(tr["e_eff_mgd"])
        ax1.plot(tr["e_eff_time"][m], tr["e_eff_mgd"][m], "k*", ms=9, zorder=4, label=r"$E_{\rm eff}$ (landing peak)")
        w, grav, d = (float(a["attrs"][x]) for x in ("omega", "gravity", "mean_diameter"))
        solid = (float(tr["amplitude"]) * w) ** 2 / (2 * grav * d)
        ax1.axhline(solid, color="k", ls="--", lw=0.9, label=r"$(A\omega)^2/(2gd)$ = " + f"{solid:.3g}")
        pos = ke[np.isfinite(ke) & (ke > 0)]
        if pos.size:
            top = 3 * max(float(np.max(pos)), solid)
            low = 0.1 * float(np.min(tr["e_eff_mgd"][m])) if m.any() else 1e-3 * top
            ax1.set_yscale("log")
            ax1.set_ylim(max(low, 1e-5 * top), top)
        ax1.set_title(f"tap {int(tr['tap'])}: Γ = {float(tr['gamma']):.3g}, A = {1e3 * float(tr['amplitude']):.3g} mm")
        ax1.legend(loc="upper right", framealpha=0.9)
        if np.isfinite(pw).any():
            tf = np.nanmax(tr["first_peak_time"]) if np.isfinite(tr["first_peak_time"]).any() else t[len(t) // 5]
            win = t <= 3 * tf
            for k in range(1, L + 1):
                c = hl.get(k)
                ax2z.plot(t[win], pw[win, k - 1], color=c or GREY, lw=1.2 if c else 0.6, zorder=3 if c else 1)
            for ax in (ax2, ax2z):
                ax.axhline(0, color="k", lw=0.5)
            # The kick dwarfs the later crashes; a symmetric log scale keeps both readable.
            pmax = float(np.nanmax(np.abs(pw)))
            late = np.abs(pw[~win]) if (~win).any() else np.array([])
            late = late[np.isfinite(late)]
            if late.size and pmax > 0 and np.max(late) < 0.2 * pmax:
                ax2.set_yscale("symlog", linthresh=max(float(np.quantile(late, 0.99)) / 10, pmax * 1e-4))
                ax2.set_ylabel("power $P$ ($m g d$ / s per grain), symlog")
            ax2.set_title("P = d(ke + pe)/dt, gain > 0, loss < 0", fontsize=10)
            ax2z.set_title("enlarged: the start of the tap", fontsize=9)
        else:
            no_data(ax2, "no potential energy in the trace")
            no_data(ax2z, "no potential energy in the trace")
    # (c) E_eff against Γ for the highlighted layers, stepwise filled and continuous open.
    for ax in (ax3, ax3l):
        ax.set_xlabel(LABEL_GAMMA)
        ax.set_ylabel(LABEL_EEFF)
    drew = False
    gmin, gmax = np.inf, 0.0
    st = stepwise_branches(a)
    slowest = a["continuous"][-1:] if a["continuous"] else []
    proto = {}
    for k, colour in (paper_layers([2, 8, 14], L) if L else []):
        for b in st:
            mk = "o" if b.get("direction") == "increasing" else "s"
            for ax in (ax3, ax3l):
                drew |= errbar(ax, b["gamma"], col(b["e_eff_mgd"], k), col(b["e_eff_mgd_sem"], k), marker=mk,
                               ls="none", color=colour, ms=4 if ax is ax3 else 3)
            proto[branch_name(b)] = dict(marker=mk, ls="none", color="k", ms=4)
            gg = np.asarray(b["gamma"], float)
            if gg.size:
                gmin, gmax = min(gmin, np.nanmin(gg)), max(gmax, np.nanmax(gg))
        for c in slowest:
            for ax in (ax3, ax3l):
                drew |= errbar(ax, c["gamma"], col(c["e_eff_mgd"], k), col(c["e_eff_mgd_sem"], k), marker="o",
                               ls="none", mfc="none", color=colour, ms=3, mew=0.7)
            proto[f"continuous {c['leg']}"] = dict(marker="o", ls="none", mfc="none", color="k", ms=4)
            gg = np.asarray(c["gamma"], float)
            if gg.size:
                gmin, gmax = min(gmin, np.nanmin(gg)), max(gmax, np.nanmax(gg))
        kg = a["kink"].get("gamma_kink", np.array([]))
        if len(kg) >= k and np.isfinite(kg[k - 1]):
            for ax in (ax3, ax3l):
                ax.axvline(kg[k - 1], color=colour, ls=":", lw=1.0)
    if drew:
        g, e = solid_line(a, 0, gmax * 1.05)
        ax3.plot(g, e, "k--", lw=1)
        g, e = solid_line(a, max(1e-3, 0.8 * gmin), gmax * 1.05)
        ax3l.plot(g, e, "k--", lw=0.8)
        ax3l.set_xscale("log")
        ax3l.set_yscale("log")
        log_ticks(ax3l.xaxis)
        ax3l.set_title("log–log; dotted: kink of each layer", fontsize=9)
        handles = [plt.Line2D([], [], **v) for v in proto.values()]
        labels = list(proto.keys())
        handles += [plt.Line2D([], [], color="k", ls="--"), plt.Line2D([], [], color="k", ls=":")]
        labels += [r"$(A\omega)^2/(2gd)$ (solid body)", "kink"]
        handles += [plt.Line2D([], [], marker="s", ls="none", color=c) for _, c in paper_layers([2, 8, 14], L)]
        labels += [f"layer {k}" for k, _ in paper_layers([2, 8, 14], L)]
        ax3.legend(handles, labels, loc="upper left", fontsize=7, framealpha=0.9)
    else:
        no_data(ax3, "no E_eff per step or tap")
        no_data(ax3l, "no E_eff per step or tap")
    save(fig, out, "fig3_energy", made)


# ------------------------------------------------------------------ figure 4

def fig_collapse(a, out, made, notes):
    L = a["L"]
    b = collapse_branch(a)
    fig = plt.figure(figsize=(14, 12.5))
    gs = gridspec.GridSpec(3, 3, width_ratios=[1, 1, 0.55], hspace=0.32, wspace=0.3)
    axes = np.array([[fig.add_subplot(gs[r, c]) for c in range(2)] for r in range(3)])
    hl = dict(paper_layers([2, 3, 8, 14], L)) if L else {}
    e_c = float(a["attrs"].get("e_c_mgd", np.nan))
    e_cs = float(a["attrs"].get("e_c_sigma_mgd", np.nan))
    xs = [("gamma", LABEL_GAMMA), ("e_eff_mgd", LABEL_EEFF), ("e_tilde", LABEL_ETILDE)]
    for r, (xkey, xlabel) in enumerate(xs):
        for cidx, (ykey, ylabel) in enumerate((("phi", LABEL_PHI), ("delta_phi", LABEL_DPHI))):
            ax = axes[r, cidx]
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            panel_letter(ax, "abcdef"[2 * r + cidx])
            if b is None or L == 0:
                no_data(ax, "no stepwise leg")
                continue
            drew = False
            xall = []
            for k in range(1, L + 1):
                x = np.asarray(b["gamma"], float) if xkey == "gamma" else col(b[xkey], k)
                y, e = col(b[ykey], k), col(b[ykey + "_sem"], k)
                colour = hl.get(k)
                kw = dict(color=colour, marker="o", ms=3.5, lw=1.2, zorder=3, label=layer_label(a, k)) if colour else \
                    dict(color=GREY, marker=".", ms=3, lw=0.6, zorder=1)
                m = finite(x, y)
                if m.any():
                    o = np.argsort(x[m])
                    ax.plot(x[m][o], y[m][o], **kw)
                    if colour:
                        errbar(ax, x[m][o], y[m][o], e[m][o], ls="none", color=colour, marker=None, zorder=3)
                    drew = True
                    xall.append(x[m])
            if not drew:
                msg = "no data"
                if xkey == "e_tilde" and not np.isfinite(e_c):
                    msg = "no Ẽ: E_c undefined (no Δφ peak)"
                elif ykey == "delta_phi":
                    msg = "no Δφ: a step needs ≥ 2 kept taps"
                no_data(ax, msg)
                continue
            xa = np.concatenate(xall)
            if xkey == "e_eff_mgd" and np.nanmin(xa) > 0 and np.nanmax(xa) / np.nanmin(xa) > 20:
                ax.set_xscale("log")
                log_ticks(ax.xaxis)
            if xkey == "e_eff_mgd" and np.isfinite(e_c):
                ax.axvline(e_c, color="k", ls="--", lw=1, label=r"$E_c$")
                if np.isfinite(e_cs):
                    ax.axvspan(e_c - e_cs, e_c + e_cs, color="tab:green", alpha=0.2, lw=0, label=r"$E_c \pm \sigma$")
            if xkey == "e_tilde":
                ax.axvline(0, color="k", ls="--", lw=1)
    # Right column: the whole pile's Δφ (the paper's inset of b), the legend and the collapse numbers.
    axp = fig.add_subplot(gs[0, 2])
    panel_letter(axp, "b', inset of b")
    axp.set_xlabel(LABEL_GAMMA)
    axp.set_ylabel(r"$\Delta\phi$")
    drew_i = False
    if b is not None:
        drew_i = errbar(axp, b["gamma"], b["delta_phi_pile"], b.get("delta_phi_pile_sem"), color="k",
                        marker="o", ms=3, lw=0.9, label="whole pile")
        drew_i |= errbar(axp, b["gamma"], b["delta_phi_layer_mean"], None, color="tab:gray", marker=".",
                         ls="--", lw=0.9, label="mean of the layers' Δφ")
    if drew_i:
        axp.legend(fontsize=7, loc="best")
    else:
        no_data(axp)
    axl = fig.add_subplot(gs[1, 2])
    axl.axis("off")
    handles = [plt.Line2D([], [], color=c, marker="o", ms=4) for c in hl.values()]
    labels = [layer_label(a, k) for k in hl]
    if L > len(hl):
        handles.append(plt.Line2D([], [], color=GREY, marker=".", lw=0.6))
        labels.append("other layers")
    handles += [plt.Line2D([], [], color="k", ls="--"), Rectangle((0, 0), 1, 1, fc="tab:green", alpha=0.2)]
    labels += [r"$E_c$ (c–d) or $\tilde E = 0$ (e–f)", r"$E_c \pm \sigma$"]
    axl.legend(handles, labels, loc="center left", fontsize=9, frameon=False)
    axt = fig.add_subplot(gs[2, 2])
    axt.axis("off")
    def num(key, fmt):
        v = float(a["attrs"].get(key, np.nan))
        return format(v, fmt) if np.isfinite(v) else "–"
    txt = [f"E_c = {num('e_c_mgd', '.3g')} ± {num('e_c_sigma_mgd', '.2g')} m g d" if np.isfinite(e_c)
           else "E_c undefined (no Δφ peak)",
           f"spread over layers: {num('e_c_spread_mgd', '.2g')} m g d",
           f"alignment gain: {num('alignment_gain', '.3g')}",
           f"({int(a['collapse'].get('n_layers_used', 0))} of {L} layers with a peak)",
           "z: layer-centre height above the floor"]
    axt.text(0.0, 0.8, "\n".join(txt), transform=axt.transAxes, va="top", fontsize=10)
    fig.suptitle(f"{'stepwise protocol' if b is None else branch_name(b)}: all {L} layers", y=0.93)
    save(fig, out, "fig4_collapse_stepwise", made)


# ------------------------------------------------------------------ figure 5

def fig_glass(a, out, made, notes):
    L = a["L"]
    fig, (ax, ins) = plt.subplots(1, 2, figsize=(13, 5.8), gridspec_kw=dict(width_ratios=[1.7, 1], wspace=0.22))
    ax.set_xlabel(LABEL_ETILDE)
    ax.set_ylabel(LABEL_PHI)
    ins.set_xlabel(LABEL_GAMMA)
    ins.set_ylabel(LABEL_PHI)
    panel_letter(ax, "a")
    ins.set_title("(b) the paper's inset: φ against Γ", loc="left", fontweight="bold", fontsize=11)
    hl = dict(paper_layers([2, 5, 8, 14], L)) if L else {}
    e_c = float(a["attrs"].get("e_c_mgd", np.nan))
    sets = []
    for b in stepwise_branches(a):
        inc = b.get("direction") == "increasing"
        sets.append((b, dict(marker="*", ms=7, mfc="none" if inc else None, mew=0.8), branch_name(b)))
    sets += [(c, dict(marker=CONT_MARKERS[i % len(CONT_MARKERS)], ms=3.5, mfc="none", mew=0.7), f"continuous {c['leg']}")
             for i, c in enumerate(a["continuous"])]
    drew = drew_g = False
    handles = {}
    for s, style, name in sets:
        for k in range(1, L + 1):
            colour = hl.get(k, GREY)
            x, y = col(s["e_tilde"], k), col(s["phi"], k)
            z = 3 if k in hl else 1
            m = finite(x, y)
            if m.any():
                ax.plot(x[m], y[m], ls="none", color=colour, zorder=z, **style)
                drew = True
                handles[name] = plt.Line2D([], [], ls="none", color="k", **style)
            g = np.asarray(s["gamma"], float)
            m = finite(g, y)
            if m.any():
                ins.plot(g[m], y[m], ls="none", color=colour, zorder=z, **{**style, "ms": style["ms"] * 0.7})
                drew_g = True
                handles.setdefault(name, plt.Line2D([], [], ls="none", color="k", **style))
    layer_h = [plt.Line2D([], [], ls="none", marker="s", color=c) for c in hl.values()]
    others = [plt.Line2D([], [], ls="none", marker="s", color=GREY)] if L > len(hl) else []
    legend = (list(handles.values()) + layer_h + others,
              list(handles.keys()) + [layer_label(a, k) for k in hl] + ["other layers"] * len(others))
    if drew:
        ax.axvline(0, color="k", ls="--", lw=1)
        # The right slope of Δφ vs E_eff, in Ẽ, as in the paper's light-red band.
        b = collapse_branch(a)
        ends = []
        if b is not None and np.isfinite(e_c):
            ep = b["collapse"].get("e_peak_mgd", np.array([]))
            for k in range(1, L + 1):
                rs = right_slope(col(b["e_eff_mgd"], k), col(b["delta_phi"], k), ep[k - 1] if len(ep) >= k else np.nan)
                if rs and a["z_centre"][k - 1] > 0:
                    ends.append((rs[1] - e_c) / a["z_centre"][k - 1])
        if ends and np.median(ends) > 0:
            ax.axvspan(0, float(np.median(ends)), color="tab:red", alpha=0.12, lw=0)
            legend[0].append(Rectangle((0, 0), 1, 1, fc="tab:red", alpha=0.12))
            legend[1].append("right slope of the Δφ peak (layer median)")
        ax.legend(*legend, loc="best", fontsize=7, framealpha=0.9)
    else:
        no_data(ax, "no Ẽ: E_c undefined (no Δφ peak)" if not np.isfinite(e_c) else "no data")
    if not drew_g:
        no_data(ins)
    elif not drew:
        ins.legend(*legend, loc="best", fontsize=7, framealpha=0.9)
    ec_txt = f"{e_c:.3g} $mgd$" if np.isfinite(e_c) else "undefined"
    fig.suptitle(f"all protocols and layers; $E_c$ = {ec_txt}", y=0.98)
    save(fig, out, "fig5_glass_transition", made)


# ------------------------------------------------------------------ index.md

CAPTIONS = {
    "fig1_setup": "Fig. 1. (a) Side view (grains within 1.5 d of the y = 0 plane) of the pile during the traced tap, coloured by the "
                  "layer-mean speed from the energy trace (blue slow, white, red fast), with the settled frame after "
                  "it; below, the container motion z_c = A sin ωt. (b) The measurement layers, paper's layers 2, 8, "
                  "14 highlighted.",
    "fig2_layers_gamma": "Fig. 2. (a–c) φ vs Γ for the bottom, middle and top highlighted layers: continuous legs "
                         "(open symbols), stepwise decreasing (×) and increasing (○); inset Γ < 4. (d–f) Δφ vs Γ of "
                         "the stepwise protocol. Error bars: SEM over realizations; shading: right slope of the Δφ "
                         "peak.",
    "fig3_energy": "Fig. 3. (a) Mean kinetic energy per grain of every layer during the traced tap (highlighted "
                   "layers in colour), E_eff as stars, (Aω)²/(2gd) dashed. (b) Power d(ke+pe)/dt, inset the start. "
                   "(c) E_eff vs Γ, stepwise (filled) and slowest continuous leg (open), the solid-body line "
                   "(Aω)²/(2gd) and the kink (dotted); inset log–log.",
    "fig4_collapse_stepwise": "Fig. 4. Stepwise protocol, all layers: φ (left) and Δφ (right) vs Γ, vs E_eff "
                              "(E_c ± σ shaded) and vs Ẽ = (E_eff − E_c)/z; inset of (b): Δφ of the whole pile "
                              "and the layer mean.",
    "fig5_glass_transition": "Fig. 5. φ vs Ẽ for every protocol and layer (stepwise ★, continuous open symbols), "
                             "right slope of the Δφ peak shaded; inset φ vs Γ.",
}


def write_index(a, out, made, notes, analysis_path):
    lines = ["# tapdem report", "", f"Analysis: `{os.path.abspath(analysis_path)}`  ",
             "Runs: " + ", ".join(f"`{s}`" for s in a["attrs"].get("sources", "").split("\n") if s), "",
             "| figure | files | caption |", "|---|---|---|"]
    for name in made:
        lines.append(f"| {name} | [{name}.png]({name}.png), [{name}.pdf]({name}.pdf) | {CAPTIONS.get(name, '')} |")
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    summary = os.path.join(os.path.dirname(os.path.abspath(analysis_path)), "summary.md")
    lines += ["", "## Summary", ""]
    if os.path.exists(summary):
        with open(summary, encoding="utf-8") as fh:
            body = fh.read().splitlines()
        lines += ["#" + l if l.startswith("#") else l for l in body[1:]]
    else:
        e_c = float(a["attrs"].get("e_c_mgd", np.nan))
        lines.append(f"E_c = {e_c:.4g} m g d (summary.md not found beside the analysis file)")
    with open(os.path.join(out, "index.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--analysis", required=True, help="analysis.h5 written by `tapdem analyze`")
    p.add_argument("--out", required=True, help="directory for the figures and index.md")
    p.add_argument("--group", default="/", help="the analysis within the file, e.g. /points/p0000 of a "
                   "sweep's aggregate.h5 (default: the whole file)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if not os.path.exists(args.analysis):
        print(f"tapdem_report: {args.analysis}: no such file", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    a = load(args.analysis, args.group)
    made, notes = [], []
    failed = []
    groups = a["branches"] + a["continuous"]
    if groups and max(int(g.get("n_realizations", 0)) for g in groups) < 2:
        notes.append("One realization: the SEM is undefined, so no error bars are drawn.")
    if a["L"] and a["L"] != PAPER_LAYERS:
        m = ", ".join(f"{p} → {k}" for p, (k, _) in zip((2, 3, 5, 8, 14), [paper_layers([p], a["L"])[0] for p in (2, 3, 5, 8, 14)]))
        notes.append(f"{a['L']} layers instead of the paper's 15: its highlighted layers map to these ({m}).")
    names = ("fig1_setup", "fig2_layers_gamma", "fig3_energy", "fig4_collapse_stepwise", "fig5_glass_transition")
    for fn, name in zip((fig_setup, fig_layers_gamma, fig_energy, fig_collapse, fig_glass), names):
        try:
            fn(a, args.out, made, notes)
        except Exception as exc:  # a bug in one figure must not cost the others; exit status says so
            traceback.print_exc()
            plt.close("all")
            fig, ax = plt.subplots(figsize=(6, 3))
            ax.axis("off")
            no_data(ax, f"{name} could not be drawn:\n{type(exc).__name__}: {exc}")
            save(fig, args.out, name, made)
            failed.append(name)
            notes.append(f"{name} could not be drawn ({type(exc).__name__}: {exc}).")
    write_index(a, args.out, made, notes, args.analysis)
    if failed:
        print(f"tapdem_report: error: {', '.join(failed)} failed (see above)", file=sys.stderr)
        return 3
    if not args.quiet:
        for n in made:
            print(f"tapdem_report: wrote {os.path.join(args.out, n)}.png/.pdf", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

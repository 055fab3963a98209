"""Figures in the style of the paper's figures 2 and 3: obstacles, the RG-RRT tree and the reference path.

``plot_plan`` draws a planning result; ``draw_obstacles``, ``draw_task`` and ``new_axes`` are the shared
helpers the tracking plots reuse.  matplotlib runs on the Agg backend (files only, no display).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["new_axes", "equal_aspect", "draw_obstacles", "draw_task", "draw_tree", "draw_path", "draw_bodies",
           "draw_invariant", "plot_plan", "plot_track", "animate_track", "save", "plot_invariant"]

OBSTACLE_STYLE = {"facecolor": "#f4a261", "edgecolor": "#9c4f14", "linewidth": 0.8, "alpha": 0.9}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


#: an equal aspect only for planes whose sides differ by at most this factor: a phase plane (position, velocity)
#: with plain names would otherwise be drawn as a thin strip
MAX_EQUAL_ASPECT = 4.0


def equal_aspect(platform) -> bool:
    """Draw the plane with an equal aspect: the platform says its axes share a unit, and the plane is not a strip."""
    w, h = platform.scenario.plane_box.width
    return bool(getattr(platform, "equal_aspect", True)) and 1 / MAX_EQUAL_ASPECT <= h / w <= MAX_EQUAL_ASPECT


def new_axes(platform, size: float = 7.0, title: str | None = None):
    """A figure and axes framing X's plane (equal aspect where ``equal_aspect``), labelled as the platform names
    its plane."""
    plt = _plt()
    pb = platform.scenario.plane_box
    w, h = pb.width
    equal = equal_aspect(platform)
    fig, ax = plt.subplots(figsize=(size, size * (min(max(h / w, 0.4), 2.5) if equal else 0.75)))
    ax.set_xlim(pb.lower[0], pb.upper[0])
    ax.set_ylim(pb.lower[1], pb.upper[1])
    if equal:
        ax.set_aspect("equal")
    ax.set_xlabel(platform.plane_labels[0])
    ax.set_ylabel(platform.plane_labels[1])
    ax.add_patch(_rect(pb.lower, pb.upper, facecolor="none", edgecolor="black", linewidth=1.2))
    if title:
        ax.set_title(title)
    return fig, ax


def _quads(lo, hi) -> list:
    """Boxes given by their plane corners lo, hi ((N, 2) each) as polygons for a PolyCollection."""
    return [[(a[0], a[1]), (b[0], a[1]), (b[0], b[1]), (a[0], b[1])] for a, b in zip(lo, hi)]


def _rect(lo, hi, **kw):
    from matplotlib.patches import Rectangle

    return Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], **kw)


def draw_obstacles(ax, scenario, label: str = "obstacle", **style) -> None:
    """Every obstacle box X_u^(i) as a filled rectangle (one legend entry)."""
    kw = {**OBSTACLE_STYLE, **style}
    for k, o in enumerate(scenario.obstacles):
        ax.add_patch(_rect(o.lower, o.upper, label=label if k == 0 else None, **kw))


def draw_task(ax, scenario) -> None:
    """Start x_0 and goal x_g markers (and the beacons, when the map has them)."""
    s, g = np.asarray(scenario.start)[list(getattr(scenario, "plane", (0, 1)))], scenario.goal
    ax.plot(s[0], s[1], marker="o", ms=10, color="#2a9d8f", mec="black", ls="none", label="start $x_0$", zorder=6)
    ax.plot(g[0], g[1], marker="*", ms=15, color="#e63946", mec="black", ls="none", label="goal $x_g$", zorder=6)
    if scenario.beacons is not None:
        b = scenario.beacons
        ax.plot(b[:, 0], b[:, 1], marker="^", ms=7, color="#6a4c93", ls="none", label="beacon", zorder=5)


def draw_tree(ax, plan, color: str = "#8aa1b1", lw: float = 0.5, dims=(0, 1)) -> None:
    """The tree's edges as one line collection (in the plane ``dims``)."""
    from matplotlib.collections import LineCollection

    if len(plan.edges):
        d = list(dims)
        seg = np.stack([plan.nodes[plan.edges[:, 0]][:, d], plan.nodes[plan.edges[:, 1]][:, d]], axis=1)
        ax.add_collection(LineCollection(seg, colors=color, linewidths=lw, label="RG-RRT tree", zorder=2))


def draw_path(ax, plan, color: str = "black", dims=(0, 1)) -> None:
    """The Dijkstra reference path: black line with red waypoints (the paper's figure 2)."""
    p = plan.nodes[plan.path][:, list(dims)]
    ax.plot(p[:, 0], p[:, 1], color=color, lw=1.6, zorder=3, label="reference path")
    ax.plot(p[1:, 0], p[1:, 1], "o", ms=2.5, color="#d62828", zorder=4, label="waypoints $x^r$")


def draw_bodies(ax, platform, states, every: int = 20, color: str = "#264653") -> None:
    """The robot's outline (``Platform.outline``; nothing for a point robot) at every ``every``-th state."""
    from matplotlib.patches import Polygon

    for k, x in enumerate(np.asarray(states)[::every]):
        outline = platform.truth.outline(x)
        if outline is None:
            return
        ax.add_patch(Polygon(outline, closed=True, fill=False, edgecolor=color, lw=0.7, zorder=5,
                             label="body" if k == 0 else None))


def save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    _plt().close(fig)
    return path


def plot_plan(platform, plan, path_png) -> Path:
    """Obstacles, tree, reference path, start and goal (and bodies along the path), titled with the tree size
    and planning time."""
    scenario = platform.scenario
    title = (f"{scenario.name}: RG-RRT {plan.n_nodes} nodes in {plan.plan_s:.2f} s, "
             f"{len(plan.reference)} waypoints, l1 length {plan.path_length_l1:.1f}")
    fig, ax = new_axes(platform, title=title)
    draw_obstacles(ax, scenario)
    draw_tree(ax, plan, dims=platform.plane_dims)
    draw_path(ax, plan, dims=platform.plane_dims)
    if len(plan.path) > 1:
        draw_bodies(ax, platform, plan.nodes[plan.path], every=max(1, len(plan.path) // 25))
    draw_invariant(ax, platform)
    draw_task(ax, scenario)
    _legend(ax)
    return save(fig, path_png)


def plot_track(platform, plan, trace, path_png) -> Path:
    """The closed loop (the paper's figures 2 middle and 3): obstacles, reference waypoints, every certified
    box [x_lo, x_hi] (green), the true states (blue) and, for the car, body outlines and localization polygons."""
    from matplotlib.collections import PolyCollection

    sc = platform.scenario
    recs = trace.trace_json()
    from .runrecord import value_stats

    g = value_stats(trace.guard_ms) or {"median": float("nan"), "p90": float("nan"), "max": float("nan")}
    title = (f"{sc.name}: {trace.status} in {trace.steps} steps, {trace.collisions} collisions, "
             f"{trace.box_escapes} box escapes\nguard {g['median']:.1f} ms median, {g['p90']:.1f} ms p90, "
             f"{g['max']:.1f} ms max")
    fig, ax = new_axes(platform, title=title)
    draw_obstacles(ax, sc)
    ref = np.asarray(plan.reference)
    if len(ref):
        ref = ref[:, list(platform.plane_dims)]
        pts = np.vstack([platform.plane_point(sc.start)[None], ref])
        ax.plot(pts[:, 0], pts[:, 1], "-", color="0.3", lw=1.0, zorder=3, label="reference path")
        ax.plot(ref[:, 0], ref[:, 1], "o", color="#d62828", ms=2.0, zorder=4, label="waypoints $x^r$")
    for i, (_, path) in enumerate(getattr(trace, "paths", [])[1:]):   # every replan's path, from where it started
        pts = platform.plane_point(np.asarray(path))
        ax.plot(pts[:, 0], pts[:, 1], "--", color="#7b2cbf", lw=0.9, zorder=3,
                label="replanned paths" if i == 0 else None)
        ax.plot(pts[0, 0], pts[0, 1], "D", color="#7b2cbf", ms=3, zorder=4)
    if recs:
        lo = platform.plane_point(np.array([r["box_lower"] for r in recs]))
        hi = platform.plane_point(np.array([r["box_upper"] for r in recs]))
        _draw_boxes(ax, lo, hi, facecolor=(0.2, 0.7, 0.3, 0.15), edgecolor=(0.1, 0.5, 0.2, 0.8), zorder=5,
                    label="certified boxes")
        _draw_predicted(ax, platform, recs)
        xs = platform.plane_point(np.array([recs[0]["x"]] + [r["x_next"] for r in recs]))
        ax.plot(xs[:, 0], xs[:, 1], "-", color="#1d4ed8", lw=0.7, zorder=6)
        ax.plot(xs[1:, 0], xs[1:, 1], "*", color="#1d4ed8", ms=2.5, zorder=6, label="true states $x_{k+1}$")
        every = max(1, len(recs) // 30)
        draw_bodies(ax, platform, [r["x_next"] for r in recs], every=every)
        polys = [np.asarray(r["polygon"]) for r in recs[::every] if "polygon" in r]
        if polys:
            ax.add_collection(PolyCollection(polys, facecolors=(0.95, 0.55, 0.0, 0.3),
                                             edgecolors=(0.8, 0.4, 0.0, 0.9), linewidths=0.5, zorder=8,
                                             label="localization $P_{xy}$"))
    draw_invariant(ax, platform)
    draw_task(ax, sc)
    _legend(ax)
    if recs:   # a zoom where the boxes are visible: the car's 1.6 m around its body, else the boxes' own extent
        _zoom(ax, platform, recs, span=1.6 if platform.truth.body is not None else None)
    return save(fig, path_png)


def _legend(ax) -> None:
    """The legend below the axes, outside the data (the zoom inset takes the right side)."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8, framealpha=0.9)


def _draw_boxes(ax, lo, hi, facecolor, edgecolor, zorder, label=None, lw=0.5) -> None:
    """Boxes [lo, hi] (plane corners) as one collection, and each box's centre as a dot of at least a pixel, so a box
    far smaller than a pixel at this scale still shows where it is."""
    from matplotlib.collections import PolyCollection

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ax.add_collection(PolyCollection(_quads(lo, hi), facecolors=facecolor, edgecolors=edgecolor, linewidths=lw,
                                     zorder=zorder, label=label))
    c = (lo + hi) / 2
    ax.scatter(c[:, 0], c[:, 1], s=1.5, marker="s", color=edgecolor, linewidths=0, zorder=zorder)


def draw_invariant(ax, platform) -> None:
    """The map's invariant set C (``[guard] invariant``), shaded under everything: its cells projected on the plane
    (beyond two dimensions a plane cell is shaded where some cell of C lies over it)."""
    C = platform.invariant
    if C is None:
        return
    d = list(platform.plane_dims)
    mask = np.asarray(C.mask)
    others = tuple(i for i in range(mask.ndim) if i not in d)
    proj = mask.any(axis=others) if others else mask
    if d[0] > d[1]:
        proj = proj.T
    ex, ey = C.edges[d[0]], C.edges[d[1]]
    mesh = ax.pcolormesh(ex, ey, np.where(proj.T, 1.0, np.nan), cmap="Greens", vmin=0, vmax=3, alpha=0.35,
                         zorder=1, shading="flat")
    # a legend cannot draw a mesh: an empty patch in the mesh's colour stands for it
    ax.fill([], [], color=mesh.cmap(1.0 / 3.0), alpha=0.35,
            label="invariant set C" + (" (projection)" if others else ""))


def _draw_predicted(ax, platform, recs, n_shown: int = 12) -> None:
    """A horizon's predicted boxes B_2 .. B_N (dashed, purple) at ``n_shown`` evenly spread steps, when the
    trace has them (horizon > 1): what the guard certified ahead of each applied step."""
    from matplotlib.collections import PolyCollection

    with_pred = [r for r in recs if "pred_lower" in r]
    if not with_pred:
        return
    quads = []
    for r in with_pred[::max(1, len(with_pred) // n_shown)]:
        lo = platform.plane_point(np.array(r["pred_lower"][1:]))
        hi = platform.plane_point(np.array(r["pred_upper"][1:]))
        quads += _quads(lo, hi)
    ax.add_collection(PolyCollection(quads, facecolors="none", edgecolors=(0.45, 0.2, 0.65, 0.9), linewidths=0.6,
                                     linestyles="--", zorder=5, label="predicted boxes $B_2 .. B_N$"))


def _zoom(ax, platform, recs, span=1.6, steps: int = 6) -> None:
    """A zoomed inset beside the map: a few consecutive steps with every certified box (and, for a robot with a
    body, the localization polygon and the body), where the full map is too coarse to show them."""
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Polygon as MplPolygon
    from matplotlib.ticker import FormatStrFormatter, MaxNLocator

    k0 = len(recs) // 3
    part = recs[k0:k0 + steps]
    P = list(platform.plane_dims)
    c = np.mean([np.asarray(r["x_next"])[P] for r in part], axis=0)
    if span is None:   # the part's boxes with a margin, at least three of its widest boxes across
        lo = np.min([np.asarray(r["box_lower"])[P] for r in part], axis=0)
        hi = np.max([np.asarray(r["box_upper"])[P] for r in part], axis=0)
        widest = np.max([np.asarray(r["box_upper"])[P] - np.asarray(r["box_lower"])[P] for r in part], axis=0)
        span = np.maximum(1.3 * np.maximum(hi - c, c - lo), 1.5 * widest)
        span = np.maximum(span, 1e-9 * (1 + np.abs(c)))
        if equal_aspect(platform):
            span = np.full(2, span.max())
    iax = ax.inset_axes([1.05, 0.0, 0.55, 0.55])
    span = np.broadcast_to(np.asarray(span, dtype=np.float64), (2,))   # half-widths per plane axis
    iax.set_xlim(c[0] - span[0], c[0] + span[0])
    iax.set_ylim(c[1] - span[1], c[1] + span[1])
    if equal_aspect(platform):
        iax.set_aspect("equal")
    iax.tick_params(labelsize=6)
    for axis in (iax.xaxis, iax.yaxis):   # readable ticks at any scale (a span of 1e-3 read "0.000" before)
        axis.set_major_locator(MaxNLocator(nbins=3))
        axis.set_major_formatter(FormatStrFormatter("%.4g"))
    iax.set_title(f"steps {part[0]['k']}-{part[-1]['k']}", fontsize=7)
    draw_obstacles(iax, platform.scenario, label=None)
    _draw_boxes(iax, [np.asarray(r["box_lower"])[P] for r in part], [np.asarray(r["box_upper"])[P] for r in part],
                facecolor=(0.2, 0.7, 0.3, 0.25), edgecolor=(0.1, 0.5, 0.2, 1.0), zorder=5, lw=0.6)
    polys = [np.asarray(r["polygon"]) for r in part if "polygon" in r]
    if polys:
        iax.add_collection(PolyCollection(polys, facecolors=(0.95, 0.55, 0.0, 0.35),
                                          edgecolors=(0.8, 0.4, 0.0, 1.0), linewidths=0.5))
    for r in part[::2] if platform.truth.body is not None else ():
        iax.add_patch(MplPolygon(platform.truth.outline(r["x_next"]), closed=True, fill=False, edgecolor="#264653",
                                 lw=0.7))
    xs = np.array([np.asarray(r["x_next"])[P] for r in part])
    iax.plot(xs[:, 0], xs[:, 1], "*", color="#1d4ed8", ms=3)
    ref = np.array([np.asarray(r["x_ref"]).reshape(-1, len(r["x_next"]))[0, P] for r in part])
    iax.plot(ref[:, 0], ref[:, 1], "o", color="#d62828", ms=2)
    ax.indicate_inset_zoom(iax, edgecolor="0.3")


def animate_track(platform, plan, trace, path_gif, max_frames: int = 200, fps: int = 10) -> Path:
    """An animated GIF of the closed loop (matplotlib.animation, Pillow writer): the reference path, the
    certified boxes appearing step by step, the true states and the body (``Platform.outline``).  Long runs
    are subsampled to at most ``max_frames`` frames (every box up to a frame's step is drawn on it)."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Polygon

    sc = platform.scenario
    recs = trace.trace_json()
    fig, ax = new_axes(platform, size=5.0, title=f"{sc.name}: {trace.status} in {trace.steps} steps")
    draw_obstacles(ax, sc)
    ref = np.asarray(plan.reference)
    if len(ref):
        pts = platform.plane_point(np.vstack([np.asarray(sc.start, float)[None], ref]))
        ax.plot(pts[:, 0], pts[:, 1], "-", color="0.3", lw=1.0, zorder=3, label="reference path")
    draw_task(ax, sc)
    lo = platform.plane_point(np.array([r["box_lower"] for r in recs])) if recs else np.zeros((0, 2))
    hi = platform.plane_point(np.array([r["box_upper"] for r in recs])) if recs else np.zeros((0, 2))
    quads = _quads(lo, hi)
    xs = platform.plane_point(np.array([recs[0]["x"]] + [r["x_next"] for r in recs])) if recs else np.zeros((0, 2))
    boxes = PolyCollection([], facecolors=(0.2, 0.7, 0.3, 0.15), edgecolors=(0.1, 0.5, 0.2, 0.8), linewidths=0.5,
                           zorder=5, label="certified boxes")
    ax.add_collection(boxes)
    (line,) = ax.plot([], [], "-", color="#1d4ed8", lw=0.8, zorder=6, label="true states")
    body = Polygon(np.zeros((3, 2)), closed=True, fill=False, edgecolor="#264653", lw=0.9, zorder=7, visible=False)
    ax.add_patch(body)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.9)
    n = len(recs)
    frames = np.unique(np.linspace(0, n, min(max(int(max_frames), 2), n + 1)).astype(int)) if n else np.array([0])

    def draw(k):
        boxes.set_verts(quads[:k])
        line.set_data(xs[: k + 1, 0], xs[: k + 1, 1])
        outline = platform.truth.outline(recs[k - 1]["x_next"] if k else sc.start) if n else None
        if outline is not None:
            body.set_xy(outline)
            body.set_visible(True)
        return boxes, line, body

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    path = Path(path_gif)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps), dpi=80)
    _plt().close(fig)
    return path


def _trajectories(ax, trajectory, a: int, b: int, label: str) -> None:
    """True states (T, n_x), or a list of such runs, in the (a, b) plane of ``ax`` (nothing for None)."""
    if trajectory is None:
        return
    runs = [trajectory] if isinstance(trajectory, np.ndarray) else list(trajectory)
    for i, t in enumerate(runs):
        t = np.asarray(t, dtype=np.float64)
        ax.plot(t[:, a], t[:, b], ".-", color="#1d3557", markersize=2, linewidth=0.6, label=label if i == 0 else None)
    ax.legend(loc="upper right", fontsize=7)


def plot_polytope(P, path_png, labels=None, trajectory=None, grid: int = 240) -> Path:
    """Slices of a polytope set P (``control.polytope``) through its equilibrium: one panel per consecutive pair of
    state dims (0-1, 2-3, ...; the other dims at x0), P shaded, X's box the axes.  ``trajectory``: true states
    (T, n_x), or a list of runs, projected on every panel."""
    plt = _plt()
    n = P.state_box.dim
    pairs = [(i, i + 1) for i in range(0, n - 1, 2)] or [(0, 0)]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.0 * len(pairs), 4.2), squeeze=False)
    names = list(labels) if labels else [f"x{i}" for i in range(n)]
    X = P.state_box
    fig.suptitle(f"P: {P.n_faces} faces, {100 * P.volume_fraction:.1f}% of X, proven slack {P.slack:.2g}; each "
                 f"panel a slice through the equilibrium", fontsize=10)
    for ax, (a, b) in zip(axes[0], pairs, strict=True):
        ga, gb = np.linspace(X.lower[a], X.upper[a], grid), np.linspace(X.lower[b], X.upper[b], grid)
        pts = np.tile(P.x0, (grid * grid, 1))
        A_, B_ = np.meshgrid(ga, gb, indexing="ij")
        pts[:, a], pts[:, b] = A_.ravel(), B_.ravel()
        inside = P.contains(pts).reshape(grid, grid)
        ax.pcolormesh(ga, gb, inside.T.astype(float), cmap="Greens", vmin=0, vmax=1.6, shading="nearest")
        _trajectories(ax, trajectory, a, b, "true state (projected)")
        ax.set_xlabel(names[a])
        ax.set_ylabel(names[b])
        ax.set_xlim(X.lower[a], X.upper[a])
        ax.set_ylim(X.lower[b], X.upper[b])
    fig.tight_layout()
    path_png = Path(path_png)
    fig.savefig(path_png, dpi=110)
    plt.close(fig)
    return path_png


def plot_invariant(C, path_png, plane=(0, 1), labels=None, obstacles=(), trajectory=None, start=None) -> Path:
    """The cells of an invariant set C in the plane ``plane``: one panel in 2-D; in more dimensions up to four
    slices along the first other state dim (any further dims at their middle cell of the finest grid).
    ``trajectory``: true states (T, n_x), or a list of such runs, drawn on every panel (in higher dimensions all of
    them, projected); ``start``: a state marked on every panel (green inside C, red outside)."""
    plt = _plt()
    a, b = int(plane[0]), int(plane[1])
    others = [d for d in range(C.dim) if d not in (a, b)]
    n_panels = 1 if not others else min(4, C.mask.shape[others[0]])
    picks = ([None] if not others else
             sorted({int(k) for k in np.linspace(0, C.mask.shape[others[0]] - 1, n_panels + 2)[1:-1]}))
    fig, axes = plt.subplots(1, len(picks), figsize=(5.0 * len(picks), 4.2), squeeze=False)
    names = list(labels) if labels else [f"x{i}" for i in range(C.dim)]
    ret = "" if getattr(C, "steps", 1) == 1 else f", returns within {C.steps} steps"
    head = f"C: {C.n_cells:,} cells, {100 * C.volume_fraction:.1f}% of the free volume{ret}"
    rng_of = lambda d, i: f"{names[d]} in [{C.edges[d][i]:.3g}, {C.edges[d][i + 1]:.3g}]"
    if len(others) > 1:   # the dims no panel varies: said once, above the panels
        head += "; " + ", ".join(rng_of(d, C.mask.shape[d] // 2) for d in others[1:])
    if len(picks) > 1:
        fig.suptitle(head, fontsize=10)
    for ax, k in zip(axes[0], picks, strict=True):
        idx = [slice(None)] * C.dim
        title = head if len(picks) == 1 else ""
        for j, d in enumerate(others):
            i = k if j == 0 else C.mask.shape[d] // 2
            idx[d] = i
            if j == 0:
                title += ("\n" if title else "") + rng_of(d, i)
        sl = C.mask[tuple(idx)]
        sl = sl if a < b else sl.T
        ax.pcolormesh(C.edges[a], C.edges[b], sl.T.astype(float), cmap="Greens", vmin=0, vmax=1.6, shading="flat")
        for o in obstacles:
            ax.add_patch(_rect(o.lower[[a, b]], o.upper[[a, b]], **{**OBSTACLE_STYLE, "alpha": 0.5}))
        _trajectories(ax, trajectory, a, b, "true state")
        if start is not None:
            st = np.asarray(start, dtype=np.float64)
            ax.plot(st[a], st[b], "o", color="#2a9d8f" if C.contains(st) else "#e63946", markersize=6,
                    label="start" + ("" if C.contains(st) else " (outside C)"))
            ax.legend(loc="upper right", fontsize=7)
        ax.set_xlim(C.edges[a][0], C.edges[a][-1])
        ax.set_ylim(C.edges[b][0], C.edges[b][-1])
        ax.set_xlabel(names[a])
        ax.set_ylabel(names[b])
        ax.set_title(title, fontsize=9)
    return save(fig, path_png)

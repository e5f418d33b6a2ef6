"""Linear stability of flat sheets in uniaxial extension: spectra, the eps/tau study,
unstable-mode maps over (Ca, KB) and mode-seeded runs (the figures of docs/stability.md).

    python examples/stability.py                      # everything (about 30 min on 2 CPU cores)
    python examples/stability.py spectra seeded       # some parts only
    python examples/stability.py --device cuda:0      # the same on a GPU

Parts: spectra (Ca = 0.2, KB = 3e-3 and 1e-3), study (eps and tau), seeded (two
unstable modes followed into their nonlinear states), maps (number of unstable
modes over a 3x3 (Ca, KB) grid, compact neo-Hookean and stretched c = 1e-5
states, with the final shapes of nonlinear runs as markers). Steady states,
analyses and runs are cached under --work, so a second call only redraws.
Meshes are coarse (n = 8 for spectra, study and seeded runs, n = 6 for the
maps) so that it all runs on a CPU.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import h5py  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import warpsheet as ws  # noqa: E402
from warpsheet.analysis import stability as st  # noqa: E402
from warpsheet.io.runfile import read_frame  # noqa: E402

INF = math.inf
SPECTRA_MESH, MAP_MESH = 8, 6
# Stretched states turned out stable down to KB = 1e-3 on this mesh: their grid reaches lower KB.
MAP_KB = {"compact": (1e-3, 3e-3, 1e-2), "stretched": (3e-4, 1e-3, 3e-3)}
MAP_CA = {"compact": (0.1, 0.2, 0.3), "stretched": (0.4, 0.45, 0.5)}
MAP_C = {"compact": 0.0, "stretched": 1e-5}
# The spectra and maps of docs/stability.md were made with tau = 0.05, before the tau study
# moved the default to 0.0125; the growth rates agree to 1e-6, the application counts do not.
DOC_TAU = 0.05
RUN_STRAIN, RUN_PERTURB = 20.0, 2e-2  # nonlinear runs of the maps: random out-of-plane noise, then this strain
MARKERS = {"flat": "o", "taco": "v", "S": "s", "M": "^", "heart": "P", "double S": "D", "roll": "*", "other": "X",
           "unbounded": ">"}


class Cache:
    """Work directory: stiff steady runs, stability files and nonlinear runs, each computed once."""

    def __init__(self, root: Path, device: str):
        self.root, self.device = root, device
        root.mkdir(parents=True, exist_ok=True)
        self.timings = root / "timings.json"
        self.times = json.loads(self.timings.read_text()) if self.timings.exists() else {}

    def _timed(self, key, fn):
        t0 = time.perf_counter()
        out = fn()
        self.times[key] = time.perf_counter() - t0
        self.timings.write_text(json.dumps(self.times, indent=1))
        return out

    def steady(self, ca: float, c: float, n: int, branch: str = "compact") -> Path:
        """Run file whose last frame is the flat steady state (a stiff sheet run to steady)."""
        path = self.root / f"steady-{branch}-ca{ca:g}-c{c:g}-n{n}.h5"
        if not path.exists():
            initial = "rest" if branch == "compact" else str(self.stretched_seed(c, n))
            scene = ws.Scene(ca=ca, c=c, kb=INF, perturb=0.0, strain=60.0, steady_tol=1e-5, max_half_length=30.0,
                             initial=initial, mesh=ws.MeshSpec(n=n), device=self.device)
            print(f"  steady state: {path.name}", flush=True)
            result = self._timed(path.name, lambda: ws.Simulation(scene).run(out=path, progress=False))
            if result.stop_reason != "steady":
                print(f"    ({result.stop_reason} at strain {result.strain:.3g}, l = {result.half_length:.3g})")
        return path

    def stretched_seed(self, c: float, n: int) -> Path:
        """A strongly stretched state: the stiff sheet at Ca = 0.5, where c = 1e-5 stops at l ~ 12."""
        return self.steady(0.5, c, n, branch="compact")

    def stability(self, tag: str, scene: ws.Scene, steady: Path, **options) -> st.StabilityResult:
        path = self.root / f"stability-{tag}.h5"
        if path.exists():
            result = st.StabilityResult.load(path)
            u, s = result.state.coordinates()  # names from the current namer
            result.names = [st.name_mode(st.real_shape(m), u, s, result.triangles) for m in result.modes]
            return result
        print(f"  stability: {path.name}", flush=True)
        positions = read_frame(steady)
        result = self._timed(path.name, lambda: st.analyse(scene.replace(device=self.device), positions,
                                                           source=str(steady), **options))
        result.save(path)
        return result

    def run(self, tag: str, scene: ws.Scene) -> Path:
        path = self.root / f"run-{tag}.h5"
        if not path.exists():
            print(f"  nonlinear run: {path.name}", flush=True)
            part = path.with_suffix(".part.h5")
            try:
                self._timed(path.name, lambda: ws.Simulation(scene.replace(device=self.device)).run(
                    out=part, progress=False, overwrite=True))
            except ws.BlowUp as exc:
                print(f"    blew up: {exc}")
            part.rename(path)
        return path


def classify_final(run: Path) -> str:
    """Name of the final shape of a run (warpsheet.analysis.classify), or 'unbounded'.

    Cuts at the centre and half-way to either end: a long stretched sheet can
    wrinkle away from its middle. The most deformed cut names the shape."""
    from warpsheet.analysis.classify import classify

    with h5py.File(run) as f:
        if f.attrs.get("stop_reason") == "unbounded":
            return "unbounded"
        x, tri = f["trajectory/positions"][-1], f["mesh/triangles"][:]
    cuts = [classify(x, triangles=tri, station=station) for station in (0.0, 0.5, -0.5)]
    return max(cuts, key=lambda c: (c.name != "flat", c.features["deviation"])).name


def flexible(ca, kb, c, n, **fields) -> ws.Scene:
    return ws.Scene(ca=ca, kb=kb, c=c, mesh=ws.MeshSpec(n=n), max_half_length=30.0, **fields)


# -- parts ---------------------------------------------------------------------------------


def spectra(cache: Cache, out: Path) -> dict:
    """Spectra at Ca = 0.2 for KB = 3e-3 and 1e-3, with top views of the modes."""
    steady = cache.steady(0.2, 0.0, SPECTRA_MESH)
    results = {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for kb, marker in ((3e-3, "o"), (1e-3, "s")):
        r = cache.stability(f"ca0.2-kb{kb:g}-n{SPECTRA_MESH}", flexible(0.2, kb, 0.0, SPECTRA_MESH), steady, k=10,
                            tau=DOC_TAU)
        results[kb] = r
        r.plot(out / f"modes-ca0.2-kb{kb:g}.png")
        ax.scatter(r.growth.real, r.growth.imag, marker=marker, facecolors="none", edgecolors="C0" if kb == 3e-3 else "C3",
                   s=50, label=f"KB = {kb:g}: {r.n_unstable} unstable")
        print(f"\nCa = 0.2, KB = {kb:g}, n = {SPECTRA_MESH}:\n{r.table()}\n{r.summary()}")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel(r"Re $\lambda_L$ (per unit strain)")
    ax.set_ylabel(r"Im $\lambda_L$")
    ax.set_title(f"10 leading eigenvalues, Ca = 0.2, neo-Hookean, n = {SPECTRA_MESH} ({r.state.positions.shape[0]} nodes)",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "spectra-ca0.2.png", dpi=130)
    plt.close(fig)
    return results


def study(cache: Cache, out: Path) -> None:
    """How the leading growth rates move with eps (10x either way), tau and the step cap."""
    steady = cache.steady(0.2, 0.0, SPECTRA_MESH)
    scene = flexible(0.2, 1e-3, 0.0, SPECTRA_MESH)
    rows = []
    for eps, tau in ((1e-5, 0.05), (1e-4, 0.05), (1e-6, 0.05), (1e-5, 0.0125), (1e-5, 0.025), (1e-5, 0.1), (1e-5, 0.2)):
        r = cache.stability(f"study-eps{eps:g}-tau{tau:g}", scene, steady, k=6, eps=eps, tau=tau)
        rows.append((f"eps = {eps:g}, tau = {tau:g}, n = {SPECTRA_MESH}", r))
    steady6 = cache.steady(0.2, 0.0, MAP_MESH)
    for dt_max in (5e-4, 2e-3):
        r = cache.stability(f"study-dtmax{dt_max:g}-n{MAP_MESH}", flexible(0.2, 1e-3, 0.0, MAP_MESH, dt_max=dt_max),
                            steady6, k=6, tau=DOC_TAU)
        rows.append((f"dt_max = {dt_max:g} (dt = {r.dt:.3g}), n = {MAP_MESH}", r))
    lines = ["| case | leading Re lambda_L (per strain) | applications | RK4 steps in all | time (s) |", "|---|---|---|---|---|"]
    for label, r in rows:
        lead = ", ".join(f"{g.real:+.6f}" for g in r.growth[:4])
        lines.append(f"| {label} | {lead} | {r.applications} | {r.applications * r.n_steps} | {r.wall_time:.0f} |")
    table = "\n".join(lines)
    (out / "study.md").write_text(table + "\n")
    print("\n" + table)


def seeded(cache: Cache, out: Path, results: dict) -> None:
    """Follow two unstable modes of Ca = 0.2, KB = 1e-3 from amplitude 1e-2 into their nonlinear states."""
    r = results[1e-3]
    stab_file = cache.root / f"stability-ca0.2-kb0.001-n{SPECTRA_MESH}.h5"
    # The leading mode, and the leading real (non-oscillating) one with a different name.
    first = 0
    unstable = [i for i in range(1, len(r.names)) if r.growth[i].real > st.UNSTABLE_MIN and r.names[i] != r.names[0]]
    second = next((i for i in unstable if abs(r.growth[i].imag) < 1e-6), unstable[0])
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4), gridspec_kw={"width_ratios": [1.4, 1, 1]})
    for j, (i, colour) in enumerate(((first, "C3"), (second, "C0"))):
        amplitude = 1e-2
        scene = flexible(0.2, 1e-3, 0.0, SPECTRA_MESH, initial=f"mode:{stab_file}#{i}", perturb=amplitude,
                         strain=12.0, steady_tol=0.0, output_every=0.1)
        run = cache.run(f"seeded-mode{i}-amp{amplitude:g}", scene)
        with h5py.File(run) as f:
            strain, traj = f["trajectory/strain"][:], f["trajectory/positions"][:]
        w = (traj - r.state.positions) @ r.state.normal
        mode = st.real_shape(r.modes[i])
        projection = np.abs(w @ mode) / (mode @ mode)
        height = np.abs(w - w.mean(axis=1, keepdims=True)).max(axis=1)
        name = classify_final(run)
        ax = axes[0]
        ax.semilogy(strain, height, color=colour, label=f"mode #{i} ({r.names[i]}): largest |w|")
        ax.semilogy(strain, projection, color=colour, ls=":", label=f"mode #{i}: projection on the mode")
        ax.semilogy(strain, amplitude * np.exp(r.growth[i].real * strain), color=colour, ls="--", lw=0.8,
                    label=rf"{amplitude:g} $e^{{\lambda_L t}}$, $\lambda_L$ = {r.growth[i].real:.3f}")
        ax2 = axes[1 + j]
        x = traj[-1]
        cut = np.abs(x[:, 2]) < 0.25 * np.abs(x[:, 2]).max()
        ax2.scatter(x[cut, 0], x[cut, 1], s=6, c=x[cut, 2], cmap="viridis")
        ax2.set_aspect("equal")
        ax2.set_ylim(-0.4, 0.4)
        ax2.set_title(f"mode #{i} at strain {strain[-1]:.0f}: classified '{name}'\n(nodes with |z| < l/4, seen along z)",
                      fontsize=8)
        ax2.set_xlabel("x")
        ax2.set_ylabel("y")
        print(f"seeded mode #{i} ({r.names[i]}, lambda_L = {r.growth[i].real:.4f}): final shape {name}, "
              f"largest |w| {height[-1]:.3g} at strain {strain[-1]:.3g}")
    axes[0].set_xlabel("strain")
    axes[0].set_ylabel("out-of-plane amplitude (a)")
    axes[0].set_ylim(3e-3, 3)
    axes[0].legend(fontsize=6)
    axes[0].set_title(f"Ca = 0.2, KB = 1e-3, n = {SPECTRA_MESH}: mode-seeded runs", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "seeded-ca0.2-kb0.001.png", dpi=130)
    plt.close(fig)


def maps(cache: Cache, out: Path, branch: str) -> None:
    """Unstable modes over (Ca, KB) for one branch, and the final shapes of nonlinear runs."""
    c = MAP_C[branch]
    cas = MAP_CA[branch]
    kbs = MAP_KB[branch]
    k = 8
    counts = np.full((len(cas), len(kbs)), np.nan)
    shapes = {}
    lines = [f"| Ca | l_s | " + " | ".join(f"KB = {kb:g}" for kb in kbs) + " |", "|---" * (len(kbs) + 2) + "|"]
    for a, ca in enumerate(cas):
        steady = cache.steady(ca, c, MAP_MESH, branch)
        with h5py.File(steady) as f:
            l_s, stop = float(f["observables/half_length"][-1]), f.attrs["stop_reason"]
        cells = []
        for b, kb in enumerate(kbs):
            tag = f"{branch}-ca{ca:g}-kb{kb:g}-n{MAP_MESH}"
            if stop != "steady":
                cells.append(f"no steady state ({stop})")
                continue
            scene = flexible(ca, kb, c, MAP_MESH, dt_max=2e-3)
            r = cache.stability(tag, scene, steady, k=k, tau=DOC_TAU)
            counts[a, b] = r.n_unstable
            run = cache.run(f"{tag}-strain{RUN_STRAIN:g}", scene.replace(
                initial=str(steady), perturb=RUN_PERTURB, seed=1, strain=RUN_STRAIN, steady_tol=0.0, output_every=0.2))
            shapes[(a, b)] = classify_final(run)
            more = "+" if r.all_unstable else ""
            lead = next(i for i, g in enumerate(r.growth) if abs(g) >= st.NEUTRAL_MAX)  # skip the neutral rotation
            cells.append(f"{r.n_unstable}{more} unstable (leading non-neutral: {r.growth[lead].real:+.2f}, "
                         f"{r.names[lead]}); run: {shapes[(a, b)]}")
        lines.append(f"| {ca:g} | {l_s:.3g} | " + " | ".join(cells) + " |")
    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    cmap = plt.get_cmap("viridis", k + 1)
    mesh = ax.pcolormesh(np.arange(len(kbs) + 1) - 0.5, np.arange(len(cas) + 1) - 0.5, counts, cmap=cmap,
                         vmin=-0.5, vmax=k + 0.5, shading="flat")
    bar = fig.colorbar(mesh, ax=ax, ticks=range(k + 1))
    bar.set_label(f"unstable modes (of the {k} leading)")
    seen = set()
    for (a, b), name in shapes.items():
        label = name if name not in seen else None
        seen.add(name)
        ax.scatter(b, a + 0.22, marker=MARKERS.get(name, "X"), s=90, c="w", edgecolors="k", label=label, zorder=3)
        n_u = counts[a, b]
        ax.text(b, a - 0.2, f"{int(n_u)}{'+' if n_u >= k else ''}", ha="center", va="center",
                color="w" if n_u < k / 2 else "k", fontsize=10)
    ax.set_xticks(range(len(kbs)), [f"{kb:g}" for kb in kbs])
    ax.set_yticks(range(len(cas)), [f"{ca:g}" for ca in cas])
    ax.set_xlabel("KB")
    ax.set_ylabel("Ca")
    what = "compact neo-Hookean states (from rest)" if branch == "compact" else "stretched states, Yeoh c = 1e-5"
    ax.set_title(f"{what}, n = {MAP_MESH} ({ws.disc(MAP_MESH).n_nodes} nodes)\n"
                 f"markers: final shape of a nonlinear run (strain {RUN_STRAIN:g} from the flat state + {RUN_PERTURB:g} "
                 "noise)", fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.28, 1.0), title="final shape", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"map-{branch}.png", dpi=130)
    plt.close(fig)
    table = "\n".join(lines)
    (out / f"map-{branch}.md").write_text(table + "\n")
    print("\n" + table)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("parts", nargs="*", default=["spectra", "seeded", "study", "compact", "stretched"],
                   help="spectra seeded study compact stretched (default: all)")
    p.add_argument("--out", default="runs/stability", help="figures and tables (docs/stability to refresh the docs)")
    p.add_argument("--work", default="runs/stability", help="cache of steady states, analyses and runs")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Cache(Path(args.work), args.device)
    t0 = time.perf_counter()
    results = None
    for part in args.parts:
        print(f"== {part} ({time.perf_counter() - t0:.0f} s)", flush=True)
        if part == "spectra":
            results = spectra(cache, out)
        elif part == "seeded":
            seeded(cache, out, results or spectra(cache, out))
        elif part == "study":
            study(cache, out)
        elif part in MAP_CA:
            maps(cache, out, part)
        else:
            raise SystemExit(f"unknown part {part!r}")
    print(f"done in {time.perf_counter() - t0:.0f} s on {args.device}")


if __name__ == "__main__":
    main()

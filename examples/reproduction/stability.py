"""Linear stability of flat sheets in uniaxial extension: spectra, the eps/tau study,
unstable-mode maps over (Ca, KB) and mode-seeded runs (the figures of docs/reports/stability.md).

    python examples/reproduction/stability.py                      # everything (about 30 min on 2 CPU cores)
    python examples/reproduction/stability.py spectra seeded       # some parts only
    python examples/reproduction/stability.py --device cuda:0      # the same on a GPU
    python examples/reproduction/stability.py spectra seeded convergence --mesh 20 --work runs/stability-n20 --out docs/stability/n20
    python examples/reproduction/stability.py compact stretched --map-mesh 12 --map-grid 6x6 --no-map-runs --work runs/stability-n12 \
        --out docs/stability/n12

Parts: spectra (Ca = 0.2, KB = 3e-3 and 1e-3), study (eps and tau), seeded (two
unstable modes followed into their nonlinear states), maps (number of unstable
modes over a 3x3 (Ca, KB) grid, compact neo-Hookean and stretched c = 1e-5
states, with the final shapes of nonlinear runs as markers). Steady states,
analyses and runs are cached under --work, so a second call only redraws.
By default the meshes are coarse (n = 8 for spectra, study and seeded runs, n = 6
for the maps) so that it all runs on a CPU in half an hour; --mesh and --map-mesh
choose others. On meshes other than n = 8 the spectra run RK4 at 2e-3 strain (FINE_STEP:
the growth rates do not depend on the step, docs/reports/stability.md), the seeded runs use
the adaptive bs32, and tau is the command's default. Part "convergence" gives the leading
growth rates at Ca = 0.2 on n = 8, 12, 16 and 20 with one step rule.
"""

from __future__ import annotations

import argparse
import json
import math
import textwrap
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import h5py  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import warpsheet as ws  # noqa: E402
from warpsheet.analysis import stability as st  # noqa: E402
from warpsheet.analysis.convergence import richardson  # noqa: E402
from warpsheet.io.runfile import read_frame, read_scene  # noqa: E402
from warpsheet.runner import sheet_thickness  # noqa: E402
from warpsheet.study.map_ensembles import MAP_RUN_STRAIN, map_finals, step_text  # noqa: E402

INF = math.inf
SPECTRA_MESH, MAP_MESH = 8, 6
# Stretched states are stable down to KB = 1e-3 on this mesh: their grid reaches lower KB.
MAP_KB = {"compact": (1e-3, 3e-3, 1e-2), "stretched": (3e-4, 1e-3, 3e-3)}
MAP_CA = {"compact": (0.1, 0.2, 0.3), "stretched": (0.4, 0.45, 0.5)}
MAP_C = {"compact": 0.0, "stretched": 1e-5}
# The n = 8 spectra and n = 6 maps of docs/reports/stability.md take tau = 0.05 (the command's default is
# 0.0125, from the tau study); the growth rates agree to 1e-6, the application counts do not.
DOC_TAU = 0.05
RUN_STRAIN, RUN_PERTURB = (
    MAP_RUN_STRAIN,
    2e-2,
)  # nonlinear runs of the maps: random out-of-plane noise, then this strain
# Finer meshes: RK4 at 2e-3 strain, 4x inside its measured elastic limit 0.81 Ca l_min at Ca = 0.2, n = 20
# (docs/accuracy.md); the bending limit still applies through the step rule.
FINE_STEP = {"dt_max": 2e-3, "dt_factor": 0.4}
FINE_TAU = 0.0125
CONVERGENCE_MESHES = (8, 12, 16, 20)
MAP_GRIDS = {
    "3x3": (MAP_CA, MAP_KB),
    "6x6": (
        {"compact": (0.1, 0.15, 0.2, 0.25, 0.3, 0.35), "stretched": (0.38, 0.4, 0.42, 0.45, 0.47, 0.5)},
        # stretched: the low KB where its modes turn unstable (at KB >= 1e-3 all were stable on n = 6);
        # Ca up to 0.5, since from 0.55 on the stiff stretched run found no steady state in 60 strain (n = 14)
        {"compact": (3e-4, 1e-3, 2e-3, 3e-3, 5e-3, 1e-2), "stretched": (1e-4, 2e-4, 3e-4, 5e-4, 1e-3, 3e-3)},
    ),
}
MARKERS = {
    "flat": "o",
    "taco": "v",
    "S": "s",
    "M": "^",
    "heart": "P",
    "double S": "D",
    "roll": "*",
    "other": "X",
    "unbounded": ">",
}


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
        # merged with what is on disc: two processes may share one work directory (disjoint parts of a map)
        self.times = {
            **(json.loads(self.timings.read_text()) if self.timings.exists() else {}),
            **self.times,
            key: time.perf_counter() - t0,
        }
        self.timings.write_text(json.dumps(self.times, indent=1))
        return out

    def steady(self, ca: float, c: float, n: int, branch: str = "compact") -> Path:
        """Run file whose last frame is the flat steady state (a stiff sheet run to steady)."""
        path = self.root / f"steady-{branch}-ca{ca:g}-c{c:g}-n{n}.h5"  # branch "compact": from rest
        if not path.exists():
            initial = "rest" if branch == "compact" else str(self.stretched_seed(c, n))
            # n = 6 and 8: fixed RK4 as in the docs; finer meshes: bs32 (fixed 5e-4 steps would take hours)
            # (a 5-strain window: over 1 strain l settles to 1e-5 while nodes still move 2e-3 a/strain,
            # above the node-speed limit of st.analyse, at Ca = 0.1, n = 20; steady_from_scene tightens further)
            stepping = (
                {"integrator": "rk4"}
                if n in (SPECTRA_MESH, MAP_MESH)
                else {"integrator": "bs32", "rtol": 1e-6, "atol": 1e-9, "steady_window": 5.0}
            )
            scene = ws.Scene(
                ca=ca,
                c=c,
                kb=INF,
                perturb=0.0,
                strain=60.0,
                steady_tol=1e-5,
                max_half_length=30.0,
                initial=initial,
                mesh=ws.MeshSpec(n=n),
                device=self.device,
                **stepping,
            )
            print(f"  steady state: {path.name}", flush=True)
            try:  # run again with a tighter test while the nodes still move faster than st.analyse accepts
                self._timed(path.name, lambda: st.steady_from_scene(scene, log=print, out=path))
            except st.NotSteadyError as exc:  # the map shows the cell as "no steady state"
                print(f"    {exc}")
        return path

    def settled(self, path: Path) -> bool:
        """Whether the last frame of run file `path` moves slower than st.analyse accepts."""
        sim = ws.Simulation(read_scene(path).replace(device=self.device))
        return st.node_speed(sim, read_frame(path)) <= st.STEADY_LIMIT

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
        result = self._timed(
            path.name, lambda: st.analyse(scene.replace(device=self.device), positions, source=str(steady), **options)
        )
        result.save(path)
        return result

    def run(self, tag: str, scene: ws.Scene) -> Path:
        path = self.root / f"run-{tag}.h5"
        if not path.exists():
            print(f"  nonlinear run: {path.name}", flush=True)
            part = path.with_suffix(".part.h5")
            try:
                self._timed(
                    path.name,
                    lambda: ws.Simulation(scene.replace(device=self.device)).run(
                        out=part, progress=False, overwrite=True
                    ),
                )
            except ws.BlowUp as exc:
                print(f"    blew up: {exc}")
            part.rename(path)
        return path


def classify_final(run: Path) -> str:
    """Name of the final shape of a run (warpsheet.analysis.classify), or 'unbounded'.

    Cuts at the centre and half-way to either end (classify_cuts): a long stretched sheet can
    wrinkle away from its middle. The most deformed cut names the shape."""
    from warpsheet.analysis.classify import classify_cuts

    with h5py.File(run) as f:
        if f.attrs.get("stop_reason") == "unbounded":
            return "unbounded"
        x, tri = f["trajectory/positions"][-1], f["mesh/triangles"][:]
    return classify_cuts(x, triangles=tri).name


def run_summary(run: Path) -> str:
    """'thickness first, last | steps | wall |' of a run file (the end of a map table row)."""
    with h5py.File(run) as f:
        x = f["trajectory/positions"]
        first, last = sheet_thickness(x[0]), sheet_thickness(x[-1])
        return f"{first:.3g}, {last:.3g} | {int(f.attrs.get('steps', 0))} | {float(f.attrs.get('wall_time', math.nan)):.0f} |"


def load_continued(directories) -> dict[str, list[dict]]:
    """Run stem -> its chain of legs (first: the run itself) from each DIR/steady_continue.json."""
    chains = {}
    for directory in directories:
        path = Path(directory) / "steady_continue.json"
        if not path.is_file():
            raise SystemExit(f"--map-continued: no {path}")
        chains |= {stem: entry["chain"] for stem, entry in json.loads(path.read_text()).items()}
    return chains


def flexible(ca, kb, c, n, **fields) -> ws.Scene:
    return ws.Scene(ca=ca, kb=kb, c=c, mesh=ws.MeshSpec(n=n), max_half_length=30.0, **fields)


def map_run(scene: ws.Scene, steady, seed: int, **fields) -> ws.Scene:
    """A map's nonlinear run: `scene` from the steady state `steady` plus RUN_PERTURB random
    out-of-plane noise of `seed`, RUN_STRAIN strain with no steady test, a frame every 0.2
    strain; `fields` replace any of these (gpu_ensemble.py runs it to the steady test)."""
    return scene.replace(
        **{
            "initial": str(steady),
            "perturb": RUN_PERTURB,
            "seed": seed,
            "strain": RUN_STRAIN,
            "steady_tol": 0.0,
            "output_every": 0.2,
            **fields,
        }
    )


# -- parts ---------------------------------------------------------------------------------


def spectrum(cache: Cache, kb: float, n: int, k: int = 10) -> tuple[st.StabilityResult, str]:
    """Ca = 0.2 spectrum on mesh n (the n = 8 ones of the docs with their original step and tau)."""
    if n == SPECTRA_MESH:
        tag = f"ca0.2-kb{kb:g}-n{n}"
        return cache.stability(tag, flexible(0.2, kb, 0.0, n), cache.steady(0.2, 0.0, n), k=k, tau=DOC_TAU), tag
    return fine_spectrum(cache, kb, n, k)


def fine_spectrum(cache: Cache, kb: float, n: int, k: int = 10) -> tuple[st.StabilityResult, str]:
    """Ca = 0.2 spectrum on mesh n with the FINE_STEP rule (the convergence study's, on every mesh)."""
    tag = f"ca0.2-kb{kb:g}-n{n}-fine"
    steady = cache.steady(0.2, 0.0, n)
    return cache.stability(tag, flexible(0.2, kb, 0.0, n, **FINE_STEP), steady, k=k, tau=FINE_TAU), tag


def spectra(cache: Cache, out: Path, n: int = SPECTRA_MESH) -> dict:
    """Spectra at Ca = 0.2 for KB = 3e-3 and 1e-3, with top views of the modes."""
    results = {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for kb, marker in ((3e-3, "o"), (1e-3, "s")):
        r, tag = spectrum(cache, kb, n)
        results[kb] = r
        r.plot(out / f"modes-ca0.2-kb{kb:g}.png")
        ax.scatter(
            r.growth.real,
            r.growth.imag,
            marker=marker,
            facecolors="none",
            edgecolors="C0" if kb == 3e-3 else "C3",
            s=50,
            label=f"KB = {kb:g}: {r.n_unstable} unstable",
        )
        (out / f"spectrum-ca0.2-kb{kb:g}.md").write_text(
            f"Ca = 0.2, KB = {kb:g}, n = {n} ({tag}):\n\n{r.table()}\n\n{r.summary()}\n"
        )
        print(f"\nCa = 0.2, KB = {kb:g}, n = {n}:\n{r.table()}\n{r.summary()}")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel(r"Re $\lambda_L$ (per unit strain)")
    ax.set_ylabel(r"Im $\lambda_L$")
    ax.set_title(
        f"10 leading eigenvalues, Ca = 0.2, neo-Hookean, n = {n} ({r.state.positions.shape[0]} nodes)", fontsize=9
    )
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
        r = cache.stability(
            f"study-dtmax{dt_max:g}-n{MAP_MESH}",
            flexible(0.2, 1e-3, 0.0, MAP_MESH, dt_max=dt_max),
            steady6,
            k=6,
            tau=DOC_TAU,
        )
        rows.append((f"dt_max = {dt_max:g} (dt = {r.dt:.3g}), n = {MAP_MESH}", r))
    lines = [
        "| case | leading Re lambda_L (per strain) | applications | RK4 steps in all | time (s) |",
        "|---|---|---|---|---|",
    ]
    for label, r in rows:
        lead = ", ".join(f"{g.real:+.6f}" for g in r.growth[:4])
        lines.append(f"| {label} | {lead} | {r.applications} | {r.applications * r.n_steps} | {r.wall_time:.0f} |")
    table = "\n".join(lines)
    (out / "study.md").write_text(table + "\n")
    print("\n" + table)


def seeded(cache: Cache, out: Path, results: dict, n: int = SPECTRA_MESH) -> None:
    """Follow two unstable modes of Ca = 0.2, KB = 1e-3 from amplitude 1e-2 into their nonlinear states."""
    r = results[1e-3]
    _, tag = spectrum(cache, 1e-3, n)
    stab_file = cache.root / f"stability-{tag}.h5"
    # n = 8: fixed RK4 as in the docs; finer meshes: the adaptive integrator of the n = 20 study
    stepping = {"integrator": "rk4"} if n == SPECTRA_MESH else {"integrator": "bs32", "rtol": 1e-4, "atol": 1e-8}
    # The leading mode, and the leading real (non-oscillating) one with a different name.
    first = 0
    unstable = [i for i in range(1, len(r.names)) if r.growth[i].real > st.UNSTABLE_MIN and r.names[i] != r.names[0]]
    second = next((i for i in unstable if abs(r.growth[i].imag) < 1e-6), unstable[0])
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4), gridspec_kw={"width_ratios": [1.4, 1, 1]})
    for j, (i, colour) in enumerate(((first, "C3"), (second, "C0"))):
        amplitude = 1e-2
        scene = flexible(
            0.2,
            1e-3,
            0.0,
            n,
            initial=f"mode:{stab_file}#{i}",
            perturb=amplitude,
            strain=12.0,
            steady_tol=0.0,
            output_every=0.1,
            **stepping,
        )
        run = cache.run(f"seeded-mode{i}-amp{amplitude:g}" + ("" if n == SPECTRA_MESH else f"-n{n}"), scene)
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
        ax.semilogy(
            strain,
            amplitude * np.exp(r.growth[i].real * strain),
            color=colour,
            ls="--",
            lw=0.8,
            label=rf"{amplitude:g} $e^{{\lambda_L t}}$, $\lambda_L$ = {r.growth[i].real:.3f}",
        )
        ax2 = axes[1 + j]
        x = traj[-1]
        cut = np.abs(x[:, 2]) < 0.25 * np.abs(x[:, 2]).max()
        ax2.scatter(x[cut, 0], x[cut, 1], s=6, c=x[cut, 2], cmap="viridis")
        ax2.set_aspect("equal")
        ax2.set_ylim(-0.4, 0.4)
        ax2.set_title(
            f"mode #{i} at strain {strain[-1]:.0f}: classified '{name}'\n(nodes with |z| < l/4, seen along z)",
            fontsize=8,
        )
        ax2.set_xlabel("x")
        ax2.set_ylabel("y")
        print(
            f"seeded mode #{i} ({r.names[i]}, lambda_L = {r.growth[i].real:.4f}): final shape {name}, "
            f"largest |w| {height[-1]:.3g} at strain {strain[-1]:.3g}"
        )
    axes[0].set_xlabel("strain")
    axes[0].set_ylabel("out-of-plane amplitude (a)")
    axes[0].set_ylim(3e-3, 3)
    axes[0].legend(fontsize=6)
    axes[0].set_title(f"Ca = 0.2, KB = 1e-3, n = {n}: mode-seeded runs", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "seeded-ca0.2-kb0.001.png", dpi=130)
    plt.close(fig)


def convergence(cache: Cache, out: Path) -> None:
    """Leading growth rates at Ca = 0.2 (KB = 3e-3 and 1e-3) on n = 8 to 20, one step rule (FINE_STEP)."""
    rows, leading, names = [], {}, {}
    for kb in (3e-3, 1e-3):
        for n in CONVERGENCE_MESHES:
            r, _ = fine_spectrum(cache, kb, n)
            # the neutral rotation left out, and a conjugate pair counted once
            lead_index = [i for i, g in enumerate(r.growth) if abs(g) >= st.NEUTRAL_MAX and g.imag >= -1e-9]
            growth = [r.growth[i] for i in lead_index]
            leading[(kb, n)] = growth
            for j, i in enumerate(lead_index[:3]):
                names[(kb, j)] = r.names[i]
            lead = ", ".join(f"{g.real:+.4f}" + (f"{g.imag:+.3f}i" if abs(g.imag) > 1e-6 else "") for g in growth[:4])
            rows.append(
                f"| {kb:g} | {n} | {r.state.positions.shape[0]} | {r.n_unstable}{'+' if r.all_unstable else ''} "
                f"| {lead} | {', '.join(r.names[i] for i in range(min(3, len(r.names))))} | {r.applications} "
                f"| {r.wall_time:.0f} |"
            )
    table = "\n".join(
        [
            "| KB | n | nodes | unstable | leading non-neutral lambda_L (per strain) | first modes "
            "| applications | time (s) |",
            "|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )
    # Richardson in h = l_min = 1/n, the fit of the critical-Ca table (mesh_trend.py)
    h = np.array([1.0 / n for n in CONVERGENCE_MESHES])
    fits = [
        "| KB | eigenvalue (non-neutral) | n = 20 | l_min -> 0 | order p | n = 20 minus the limit |",
        "|---|---|---|---|---|---|",
    ]
    for kb in (3e-3, 1e-3):
        for j in range(3):
            values = np.array([leading[(kb, n)][j].real for n in CONVERGENCE_MESHES])
            fit = richardson(h, values)
            steps = ", ".join(f"{d:+.4f}" for d in np.diff(values))
            if 0.3 < fit["p"] < 6 and fit["ca0_err"] < 0.25 * abs(values[-1] - values[0]) + 1e-4:
                fits.append(
                    f"| {kb:g} | {j + 1} | {values[-1]:+.4f} | {fit['ca0']:+.4f} +- {fit['ca0_err']:.4f} "
                    f"| {fit['p']:.2f} +- {fit['p_err']:.2f} | {values[-1] - fit['ca0']:+.4f} |"
                )
            else:  # the changes do not shrink geometrically yet: no limit is claimed
                fits.append(
                    f"| {kb:g} | {j + 1} | {values[-1]:+.4f} | not in the asymptotic range (changes {steps}) | | |"
                )
    table += (
        "\n\nFit Re lambda_L(h) = lambda_0 + A h^p over n = 8 to 20; the uncertainty is the larger of the fit's standard "
        "error and the change when n = 8 is dropped.\n\n" + "\n".join(fits)
    )
    (out / "convergence.md").write_text(table + "\n")
    print("\n" + table)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, kb in zip(axes, (3e-3, 1e-3)):
        h = np.array([1.0 / n for n in CONVERGENCE_MESHES])
        for j in range(3):
            values = [leading[(kb, n)][j].real if len(leading[(kb, n)]) > j else np.nan for n in CONVERGENCE_MESHES]
            pair = " (complex pair)" if abs(leading[(kb, CONVERGENCE_MESHES[-1])][j].imag) > 1e-6 else ""
            ax.plot(h, values, "o-", label=f"eigenvalue {j + 1}{pair}: {names[(kb, j)]}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel("1 / n (mesh spacing, in disc radii)")
        ax.set_ylabel(r"Re $\lambda_L$ (per unit strain)")
        ax.set_title(f"Ca = 0.2, KB = {kb:g}: n = " + ", ".join(map(str, CONVERGENCE_MESHES)), fontsize=9)
        ax.set_xlim(0, None)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "convergence-ca0.2.png", dpi=130)
    plt.close(fig)


def steady_check(cache: Cache, out: Path, n: int) -> None:
    """The Ca = 0.2, KB = 1e-3 spectrum about a steady state converged 100x tighter
    (steady_tol 1e-7, rtol 1e-8) than the one the spectra use: how much the residual
    drift of the state moves the growth rates."""
    base, _ = spectrum(cache, 1e-3, n)
    path = cache.root / f"steady-tight-ca0.2-c0-n{n}.h5"
    if not path.exists():
        scene = ws.Scene(
            ca=0.2,
            c=0.0,
            kb=INF,
            perturb=0.0,
            strain=80.0,
            steady_tol=1e-7,
            max_half_length=30.0,
            mesh=ws.MeshSpec(n=n),
            device=cache.device,
            integrator="bs32",
            rtol=1e-8,
            atol=1e-11,
        )
        cache._timed(path.name, lambda: ws.Simulation(scene).run(out=path, progress=False))
    fields = FINE_STEP if n != SPECTRA_MESH else {}
    tight = cache.stability(
        f"ca0.2-kb0.001-n{n}-tight",
        flexible(0.2, 1e-3, 0.0, n, **fields),
        path,
        k=10,
        tau=FINE_TAU if n != SPECTRA_MESH else DOC_TAU,
    )
    rows = ["| # | lambda_L (steady_tol 1e-5) | lambda_L (steady_tol 1e-7) | difference |", "|---|---|---|---|"]
    for i, (a, b) in enumerate(zip(base.growth, tight.growth)):
        rows.append(f"| {i} | {a.real:+.6f}{a.imag:+.4f}i | {b.real:+.6f}{b.imag:+.4f}i | {abs(a - b):.1e} |")
    text = (
        f"Ca = 0.2, KB = 1e-3, n = {n}: steady-state residual {base.steady_residual:.2g} against "
        f"{tight.steady_residual:.2g} a/strain\n\n" + "\n".join(rows)
    )
    (out / "steady-check.md").write_text(text + "\n")
    print(text)


def step_check(cache: Cache, out: Path, n: int, ca: float = 0.4) -> None:
    """Growth rates of a stretched state (Ca = ca, c = 1e-5, KB = 1e-4) with the RK4 step inside
    Phi_tau at 2e-3, 1e-3 and 5e-4 strain: unchanged where each step is stable."""
    steady = cache.steady(ca, 1e-5, n, "stretched")
    rows = ["| dt_max | dt | leading lambda_L (per strain) | unstable | time (s) |", "|---|---|---|---|---|"]
    for dt_max in (2e-3, 1e-3, 5e-4):
        scene = flexible(ca, 1e-4, 1e-5, n, dt_max=dt_max, dt_factor=0.4)
        r = cache.stability(f"stepcheck-ca{ca:g}-kb0.0001-n{n}-dtmax{dt_max:g}", scene, steady, k=6, tau=FINE_TAU)
        lead = ", ".join(f"{g.real:+.6f}{g.imag:+.4f}i" for g in r.growth[:6:2])
        rows.append(f"| {dt_max:g} | {r.dt:.3g} | {lead} | {r.n_unstable} | {r.wall_time:.0f} |")
    text = "\n".join(rows)
    name = "step-check.md" if ca == 0.4 else f"step-check-ca{ca:g}.md"
    (out / name).write_text(f"Stretched state, Ca = {ca:g}, c = 1e-5, KB = 1e-4, n = {n}:\n\n{text}\n")
    print(text)


def maps(
    cache: Cache,
    out: Path,
    branch: str,
    n: int = MAP_MESH,
    grid: str = "3x3",
    runs: bool = True,
    run_kb_max: float = INF,
    run_kb_min: float = 0.0,
    run_seeds: tuple[int, ...] = (1,),
    seeds_kb_max: float = INF,
    spectra: bool = True,
    continued: dict | None = None,
    spectra_kb: tuple[float, ...] | None = None,
    finals: tuple[dict, list[dict]] | None = None,
) -> None:
    """Unstable modes over (Ca, KB) for one branch, and (runs) the final shapes of nonlinear runs
    (at run_kb_min <= KB <= run_kb_max, one per seed of run_seeds, or only the first seed at
    KB > seeds_kb_max, where the shapes do not compete; on meshes other than n = 6 by
    bs32, rtol 1e-4, as the n = 20 study). Without `spectra` only the spectra already computed are
    shown, so that one process can compute the spectra and another the runs of one map;
    `spectra_kb` limits the computed spectra to those KB, so that two processes share one map.
    `continued` (run stem -> its chain of steady_continue.py legs, load_continued) replaces a
    run's shape after RUN_STRAIN by that of its chain's last leg. `finals` (map_finals) draws
    instead each sheet of GPU ensembles run to the steady test, with no run of this script."""
    continued = continued or {}
    ensemble_finals, final_reports = finals or ({}, [])
    c = MAP_C[branch]
    cas = MAP_GRIDS[grid][0][branch]
    kbs = MAP_GRIDS[grid][1][branch]
    k = 8
    counts = np.full((len(cas), len(kbs)), np.nan)
    shapes = {}  # (a, b) -> final shape of each seed's run
    extended = set()  # (a, b, seed index) whose shape is that of a continued chain
    chain_rows = [
        f"| Ca | KB | seed | shape at strain {RUN_STRAIN:g} | final shape | stop, at total strain | l | legs | steps | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    final_rows = [
        f"| Ca | KB | seed | shape at strain {RUN_STRAIN:g} | final shape | first steady at strain | "
        "last leg's stop, at strain | l there | last leg |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    run_rows = [
        "| Ca | KB | seed | final shape | thickness at the start, at the end (a) | steps | wall (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    lines = ["| Ca | l_s | " + " | ".join(f"KB = {kb:g}" for kb in kbs) + " |", "|---" * (len(kbs) + 2) + "|"]
    for a, ca in enumerate(cas):
        steady = cache.steady(ca, c, n, branch)
        with h5py.File(steady) as f:
            l_s, stop = float(f["observables/half_length"][-1]), f.attrs["stop_reason"]
        # st.analyse's own criterion, the node speed: a run stopped by its strain limit may have settled
        # (steady_from_scene accepts it), and one stopped by its steady test may not have
        settled = cache.settled(steady)
        cells = []
        for b, kb in enumerate(kbs):
            tag = f"{branch}-ca{ca:g}-kb{kb:g}-n{n}"
            if not settled:
                cells.append(f"no steady state ({stop})")
                continue
            if n == MAP_MESH:
                scene, tau = flexible(ca, kb, c, n, dt_max=2e-3), DOC_TAU
            else:
                scene, tau = flexible(ca, kb, c, n, **FINE_STEP), FINE_TAU
            compute = spectra and (
                spectra_kb is None or any(np.isclose(kb, x, rtol=1e-9, atol=0.0) for x in spectra_kb)
            )
            if compute or (cache.root / f"stability-{tag}.h5").exists():
                r = cache.stability(tag, scene, steady, k=k, tau=tau)
                counts[a, b] = r.n_unstable
                more = "+" if r.all_unstable else ""
                cell = (
                    f"{r.n_unstable}{more} unstable (leading non-neutral: {r.growth[r.leading].real:+.2f}, "
                    f"{r.names[r.leading]})"
                )
            else:
                cell = "spectrum not computed"
            mine = sorted(
                (
                    (key, row)
                    for key, row in ensemble_finals.items()
                    if np.isclose(key[0], ca, rtol=1e-9, atol=0) and np.isclose(key[1], kb, rtol=1e-9, atol=0)
                ),
                key=lambda item: item[0],
            )
            if mine:
                shapes[(a, b)] = [row["shape"] for _, row in mine]
                extended.update((a, b, j) for j, (_, row) in enumerate(mine) if row["first_steady"] is not None)
                for (_, _, seed), row in mine:
                    first = "-" if row["first_steady"] is None else f"{row['first_steady']:.4g}"
                    final_rows.append(
                        f"| {ca:g} | {kb:g} | {seed} | {row[f'shape_at_strain_{RUN_STRAIN:g}'] or '-'} | "
                        f"{row['shape']} | {first} | {row['stop']}, {row['strain']:.4g} | "
                        f"{row['half_length']:.6f} | {row['file']} |"
                    )
                labels = [
                    f"{row['shape']} (steady at strain {row['first_steady']:.4g})"
                    if row["first_steady"]
                    else f"{row['shape']} ({row['stop']} at strain {row['strain']:.4g})"
                    for _, row in mine
                ]
                cell += (
                    f"; final: {labels[0]}"
                    if len(labels) == 1
                    else f"; final (seeds {', '.join(str(key[2]) for key, _ in mine)}): {', '.join(labels)}"
                )
            elif runs and run_kb_min <= kb <= run_kb_max:
                stepping = (
                    {"integrator": "rk4"} if n == MAP_MESH else {"integrator": "bs32", "rtol": 1e-4, "atol": 1e-8}
                )
                finals, labels = [], []  # each seed's final shape, and that with where its chain stopped
                for seed in run_seeds if kb <= seeds_kb_max else run_seeds[:1]:  # seed 1's file has no seed suffix
                    run = cache.run(
                        f"{tag}-strain{RUN_STRAIN:g}" + ("" if seed == 1 else f"-seed{seed}"),
                        map_run(scene, steady, seed, **stepping),
                    )
                    early = final = label = classify_final(run)
                    run_rows.append(f"| {ca:g} | {kb:g} | {seed} | {early} | " + run_summary(run))
                    chain = continued.get(run.stem)
                    if chain and len(chain) > 1 and chain[-1].get("status") != "failed":
                        last = chain[-1]
                        final = classify_final(Path(last["file"]))
                        label = f"{final} ({last['stop_reason']} at strain {last['total_strain']:.4g})"
                        extended.add((a, b, len(finals)))
                        chain_rows.append(
                            f"| {ca:g} | {kb:g} | {seed} | {early} | {final} | {last['stop_reason']}, "
                            f"{last['total_strain']:.4g} | {last['l']:.5g} | {len(chain) - 1} | "
                            f"{sum(int(leg['steps']) for leg in chain[1:])} | "
                            f"{sum(float(leg['wall_time_s']) for leg in chain[1:]):.0f} |"
                        )
                    finals.append(final)
                    labels.append(label)
                shapes[(a, b)] = finals
                cell += (
                    f"; run: {labels[0]}"
                    if len(labels) == 1
                    else f"; runs (seeds {', '.join(map(str, run_seeds))}): {', '.join(labels)}"
                )
            cells.append(cell)
        lines.append(f"| {ca:g} | {l_s:.3g} | " + " | ".join(cells) + " |")
    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    cmap = plt.get_cmap("viridis", k + 1)
    mesh = ax.pcolormesh(
        np.arange(len(kbs) + 1) - 0.5,
        np.arange(len(cas) + 1) - 0.5,
        counts,
        cmap=cmap,
        vmin=-0.5,
        vmax=k + 0.5,
        shading="flat",
    )
    bar = fig.colorbar(mesh, ax=ax, ticks=range(k + 1))
    bar.set_label(f"unstable modes (of the {k} leading)")
    seen = set()
    for (a, b), names in shapes.items():
        for j, name in enumerate(names):  # one marker per seed, side by side
            label = name if name not in seen else None
            seen.add(name)
            ax.scatter(
                b + 0.26 * (j - (len(names) - 1) / 2),
                a + 0.22,
                marker=MARKERS.get(name, "X"),
                s=90 if len(names) == 1 else 40,
                c="w",
                label=label,
                zorder=3,
                edgecolors="r" if (a, b, j) in extended else "k",
                linewidths=1.6 if (a, b, j) in extended else 1.0,
            )
    for a, b in zip(*np.nonzero(np.isfinite(counts))):
        n_u = counts[a, b]
        ax.text(
            b,
            a - (0.2 if shapes else 0.0),
            f"{int(n_u)}{'+' if n_u >= k else ''}",
            ha="center",
            va="center",
            color="w" if n_u < k / 2 else "k",
            fontsize=10,
        )
    ax.set_xticks(range(len(kbs)), [f"{kb:g}" for kb in kbs])
    ax.set_yticks(range(len(cas)), [f"{ca:g}" for ca in cas])
    ax.set_xlabel("KB")
    ax.set_ylabel("Ca")
    what = "compact neo-Hookean states (from rest)" if branch == "compact" else "stretched states, Yeoh c = 1e-5"
    runs_per_cell = sorted({len(v) for v in shapes.values()})
    start = "flat" if branch == "compact" else "the stretched steady state"
    if ensemble_finals:
        device = next(iter(final_reports[-1]["meta"]["devices"].values()))
        markers = (
            f"markers: final shape from {start} + {RUN_PERTURB:g} noise, run by RK4 (step "
            f"{step_text(final_reports)}) to the steady test (1e-4 over 5 strain), red edge, or to its strain limit, black "
            f"edge; seeds left to right; {sum(r['steps'] for r in final_reports)} steps in "
            f"{len(final_reports)} ensemble legs, {sum(r['wall_seconds'] for r in final_reports):.0f} s on "
            f"{device} (examples/reproduction/n20/gpu_ensemble.py --map)"
        )
    elif shapes:
        markers = (
            f"markers: shape after {RUN_STRAIN:g} strain from {start} + {RUN_PERTURB:g} noise"
            + ("" if math.isinf(run_kb_max) and run_kb_min == 0 else f" ({run_kb_min:g} <= KB <= {run_kb_max:g})")
            + (
                ""
                if runs_per_cell == [1]
                else f"; left to right: seeds {', '.join(map(str, run_seeds))}"
                + ("" if math.isinf(seeds_kb_max) else f" (KB <= {seeds_kb_max:g}; seed {run_seeds[0]} above)")
            )
            + ("; red edge: continued to the steady test (or its strain limit), its final shape" if extended else "")
        )
    else:
        markers = "blank: no steady state of the stiff sheet"
    width, size = (95, 7) if ensemble_finals else (80, 8)
    ax.set_title(
        f"{what}, n = {n} ({ws.disc(n).n_nodes} nodes)\n" + "\n".join(textwrap.wrap(markers, width)), fontsize=size
    )
    if shapes:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.28, 1.0), title="final shape", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"map-{branch}.png", dpi=130)
    plt.close(fig)
    table = "\n".join(lines)
    (out / f"map-{branch}.md").write_text(table + "\n")
    if ensemble_finals:
        (out / f"map-{branch}-final.md").write_text(
            f"Final shapes of the {branch} map, n = {n}: each sheet from "
            f"{'the flat' if branch == 'compact' else 'the stretched'} steady state plus {RUN_PERTURB:g} "
            "random out-of-plane noise, run by RK4 in GPU ensembles (examples/reproduction/n20/gpu_ensemble.py "
            "--map) to the steady test (1e-4 over 5 strain) or its strain limit. A later leg starts every sheet "
            "again, and a steady one passes the test again a window later.\n\n" + "\n".join(final_rows) + "\n"
        )
    elif shapes:
        (out / f"map-{branch}-runs.md").write_text(
            f"Nonlinear runs of the {branch} map, n = {n}: {RUN_STRAIN:g} strain from the flat steady state plus "
            f"{RUN_PERTURB:g} random out-of-plane noise (thickness: the smallest principal extent).\n\n"
            + "\n".join(run_rows)
            + "\n"
            + (
                ""
                if not extended
                else "\nRuns continued by examples/reproduction/n20/steady_continue.py (legs without perturbation, "
                "the steady test 1e-4 over 5 strain) until they pass the steady test or reach its --until; "
                f"their final shape replaces the one at strain {RUN_STRAIN:g} in the map:\n\n"
                + "\n".join(chain_rows)
                + "\n"
            )
        )
    print("\n" + table)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "parts",
        nargs="*",
        default=["spectra", "seeded", "study", "compact", "stretched"],
        help="spectra seeded study convergence compact stretched (default: all but convergence)",
    )
    p.add_argument("--out", default="runs/stability", help="figures and tables (docs/stability to refresh the docs)")
    p.add_argument("--work", default="runs/stability", help="cache of steady states, analyses and runs")
    p.add_argument("--device", default="cpu")
    p.add_argument("--mesh", type=int, default=SPECTRA_MESH, help="mesh n of the spectra and seeded runs (default 8)")
    p.add_argument("--map-mesh", type=int, default=MAP_MESH, help="mesh n of the maps (default 6)")
    p.add_argument("--map-grid", choices=sorted(MAP_GRIDS), default="3x3", help="(Ca, KB) points of the maps")
    p.add_argument("--no-map-runs", action="store_true", help="maps of unstable modes only, without nonlinear runs")
    p.add_argument("--check-ca", type=float, default=0.4, help="stepcheck: Ca of the stretched state")
    p.add_argument("--map-run-kb-max", type=float, default=INF, help="nonlinear runs of the maps only at KB <= this")
    p.add_argument("--map-run-kb-min", type=float, default=0.0, help="nonlinear runs of the maps only at KB >= this")
    p.add_argument("--map-run-seeds", default="1", help="comma-separated seeds of the maps' nonlinear runs (default 1)")
    p.add_argument(
        "--map-run-seeds-kb-max",
        type=float,
        default=INF,
        help="maps: run every seed only at KB <= this, the first seed alone above",
    )
    p.add_argument(
        "--map-continued",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="maps: a steady_continue.py --out DIR whose chains continue map runs (repeatable)",
    )
    p.add_argument(
        "--map-final",
        type=Path,
        action="append",
        default=[],
        metavar="JSON",
        help="maps: markers from gpu_ensemble.py --map OUT.json files (first to last; repeatable), "
        "each sheet's final shape, instead of this script's runs (implies --no-map-runs)",
    )
    p.add_argument(
        "--map-no-spectra",
        action="store_true",
        help="maps: compute no spectrum, show those already in --work (runs in a second process)",
    )
    p.add_argument(
        "--map-spectra-kb",
        default=None,
        metavar="KB,KB",
        help="maps: compute spectra only at these KB, show the others already in --work "
        "(two processes sharing one map; compute the steady states first with --map-no-spectra)",
    )
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Cache(Path(args.work), args.device)
    t0 = time.perf_counter()
    results = None
    for part in args.parts:
        print(f"== {part} ({time.perf_counter() - t0:.0f} s)", flush=True)
        if part == "spectra":
            results = spectra(cache, out, args.mesh)
        elif part == "seeded":
            seeded(cache, out, results or spectra(cache, out, args.mesh), args.mesh)
        elif part == "study":
            study(cache, out)
        elif part == "convergence":
            convergence(cache, out)
        elif part == "steadycheck":
            steady_check(cache, out, args.mesh)
        elif part == "stepcheck":
            step_check(cache, out, args.map_mesh, args.check_ca)
        elif part in MAP_CA:
            maps(
                cache,
                out,
                part,
                args.map_mesh,
                args.map_grid,
                runs=not (args.no_map_runs or args.map_final),
                run_kb_max=args.map_run_kb_max,
                run_kb_min=args.map_run_kb_min,
                run_seeds=tuple(int(s) for s in args.map_run_seeds.split(",")),
                seeds_kb_max=args.map_run_seeds_kb_max,
                spectra=not args.map_no_spectra,
                continued=load_continued(args.map_continued),
                spectra_kb=None
                if args.map_spectra_kb is None
                else tuple(float(kb) for kb in args.map_spectra_kb.split(",")),
                finals=map_finals(args.map_final) if args.map_final else None,
            )
        else:
            raise SystemExit(f"unknown part {part!r}")
    print(f"done in {time.perf_counter() - t0:.0f} s on {args.device}")


if __name__ == "__main__":
    main()

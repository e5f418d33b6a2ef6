"""`warpsheet warmup`: compile ahead of time the kernels that runs load, so that the first
run on a machine (or after an upgrade of Warp) starts at once.

Warp compiles a kernel module the first time it is loaded and keeps it in its kernel cache
(`~/.cache/warp/<version>`, or `WARP_CACHE_PATH`). Without scene files this compiles the
step kernels of the common scenes: the main job (flexible sheet with repulsion, dopri5),
the default of a scene file (stiff sheet, the default integrator) and a flexible RK4 scene
(the study's rule), in the precisions asked for. With scene files it compiles what those
scenes need. Modules already in the cache are only counted.
"""

from __future__ import annotations

import time

from warpsheet.cli.common import DEFAULT_SCENE, add_device_arg, log
from warpsheet.core.scene import Scene, SceneError

PRECISIONS = ("float64", "float32")


def common_scenes(device: str, precisions: list[str]) -> list[tuple[str, Scene]]:
    """(label, scene) of the scenes whose kernels warmup compiles by default (tiny meshes: the
    kernels do not depend on the mesh size)."""
    main_job = Scene.parse_toml_text(DEFAULT_SCENE, "default")
    out = []
    for precision in precisions:
        fields = {"device": device, "precision": precision, "mesh": {"n": 2}}
        out += [
            (f"main job ({precision})", Scene.from_dict({**main_job, **fields})),
            (f"stiff sheet, {Scene().integrator} ({precision})", Scene.from_dict(fields)),  # the scene defaults
            (f"flexible sheet, rk4 ({precision})", Scene.from_dict({**fields, "kb": 1e-3, "integrator": "rk4"})),
        ]
    return out


def step_kernels(scene: Scene) -> tuple[list, list]:
    """The kernels a run of `scene` loads, none loaded yet: (the Stokeslet sum's, which take the
    longest to compile, then the other terms' and the integrator's)."""
    from warpsheet.core import integrators
    from warpsheet.core.engine import build_mesh
    from warpsheet.core.model import Model

    mesh = build_mesh(scene.mesh)
    model = Model([scene], mesh, scene.device, load=False)
    integ = integrators.make(scene.integrator, model, scene.step_size(mesh.l_min), rtol=scene.rtol, atol=scene.atol)
    slow = model.stokeslet_sum.kernels() if model.device.is_cpu else []
    slow_ids = {id(k) for k in slow}
    return slow, [k for k in model.kernels() + integ.kernels_used() if id(k) not in slow_ids]


def cmd_warmup(args) -> int:
    precisions = list(PRECISIONS) if args.precision == "both" else [args.precision]
    if args.scene:
        from warpsheet.cli.common import load_scene

        scenes = [(path, load_scene(path, args.set, args.device)) for path in args.scene]
    else:
        if args.set:
            raise SceneError("--set: give scene files to warm up (the common scenes take no overrides)")
        scenes = common_scenes(args.device or "cpu", precisions)
    from warpsheet.core.device import check_device  # Warp: only once the flags are good

    device = check_device(scenes[0][1].device)
    for label, scene in scenes:
        if check_device(scene.device) != device:
            raise SceneError(f"scene.device of {label}: {scene.device}; warmup compiles for one device at a time")
    from tqdm import tqdm

    from warpsheet.core import kernel_loading

    start = time.perf_counter()
    kernels = [step_kernels(scene) for _, scene in scenes]
    # The slowest first, so that they start at once and the small ones fill the other cores.
    modules = kernel_loading.modules_of(
        [k for slow, _ in kernels for k in slow] + [k for _, rest in kernels for k in rest]
    )
    todo = kernel_loading.uncached(modules, device)
    todo = modules if todo is None else todo
    log(
        f"warmup: {len(modules)} kernel modules for {', '.join(label for label, _ in scenes)} on {device}; "
        f"{len(modules) - len(todo)} already cached, {len(todo)} to compile "
        f"({kernel_loading.default_workers() if args.workers is None else args.workers} at a time)"
    )
    bar = tqdm(total=len(todo), unit="module", disable=args.quiet or not todo, leave=False)
    try:
        kernel_loading.load(todo, device, workers=args.workers, on_loaded=lambda m: bar.update(1))
    finally:
        bar.close()
    log(f"warmup: done in {time.perf_counter() - start:.1f} s; kernel cache: {kernel_loading.cache_dir()}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "warmup", help="compile the kernels that runs use, ahead of the first run", description=__doc__
    )
    p.add_argument("scene", nargs="*", help="scene TOML files to compile for (default: the common scenes)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field of the scene files (repeatable)",
    )
    add_device_arg(p)
    p.add_argument(
        "--precision",
        choices=(*PRECISIONS, "both"),
        default="float64",
        help="precisions of the common scenes (default float64; scene files say their own)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        choices=range(0, 65),
        metavar="N",
        help="compile threads (default: one per core, at most 4)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_warmup)

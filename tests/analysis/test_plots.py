"""Pictures of a run file: the plot, the snapshot and the movie have the size asked
for and are not blank; bad outputs are refused with one line (exit code 2)."""

import numpy as np
import pytest
from PIL import Image

import warpsheet as ws
from warpsheet import cli
from warpsheet.analysis import plots


@pytest.fixture(scope="module")
def run_file(tmp_path_factory, cpu):
    path = tmp_path_factory.mktemp("plots") / "run.h5"
    scene = ws.Scene(
        ca=0.3,
        kb=1e-3,
        strain=0.4,
        output_every=0.1,
        dt_max=2e-3,
        perturb=0.05,
        steady_tol=0.0,
        seed=2,
        mesh=ws.MeshSpec(n=4),
    )
    ws.Simulation(scene).run(out=path, progress=False)
    return path


def pixels(image) -> np.ndarray:
    return np.asarray(image.convert("RGB"), dtype=np.float64)


def assert_not_blank(rgb: np.ndarray):
    # A blank (single-colour) picture has zero variance; a drawn figure has lines, text and a sheet.
    assert rgb.std() > 10.0
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50


def test_plot_size_and_content(run_file, tmp_path):
    out = plots.plot(run_file, tmp_path / "plot.png")
    with Image.open(out) as im:
        assert im.size == plots.PLOT_SIZE
        assert_not_blank(pixels(im))


def test_snapshot_size_content_and_frame_choice(run_file, tmp_path):
    first = plots.snapshot(run_file, tmp_path / "first.png", strain=0.0, size=(1200, 600), dpi=150)
    last = plots.snapshot(run_file, tmp_path / "last.png")
    with Image.open(first) as a, Image.open(last) as b:
        assert a.size == (1200, 600) and b.size == plots.SNAPSHOT_SIZE
        assert_not_blank(pixels(a))
        assert_not_blank(pixels(b))
    # The sheet is drawn in both panels: the left and right halves both hold shaded (non-white)
    # pixels beyond the axes' lines and text, and the colour bar adds the coloured scale.
    rgb = pixels(Image.open(last))
    shaded = rgb.max(axis=2) < 200
    width = rgb.shape[1]
    assert shaded[:, : width // 2].sum() > 2000 and shaded[:, width // 2 :].sum() > 2000
    colourful = (rgb.max(axis=2) - rgb.min(axis=2)) > 40
    assert colourful.sum() > 1000
    with pytest.raises(ws.SceneError, match="strain"):
        plots.snapshot(run_file, tmp_path / "late.png", strain=5.0)


def test_gif_movie_frames(run_file, tmp_path):
    out = plots.movie(run_file, tmp_path / "movie.gif", every=2, size=(400, 200), dpi=50, progress=False)
    with Image.open(out) as im:
        assert im.size == (400, 200)
        assert im.n_frames == 3  # frames 0, 2, 4 of 5
        im.seek(im.n_frames - 1)
        assert_not_blank(pixels(im))


def test_mp4_needs_ffmpeg(run_file, tmp_path):
    from matplotlib import animation

    if animation.writers.is_available("ffmpeg"):
        out = plots.movie(run_file, tmp_path / "movie.mp4", every=2, size=(400, 200), dpi=50, progress=False)
        assert out.stat().st_size > 0
    else:
        with pytest.raises(ws.SceneError, match="ffmpeg"):
            plots.movie(run_file, tmp_path / "movie.mp4")
        assert not (tmp_path / "movie.mp4").exists()


def test_command_line(run_file, tmp_path):
    snap = tmp_path / "snap.png"
    assert cli.main(["snapshot", str(run_file), "--strain", "0.2", "--out", str(snap)]) == 0
    with Image.open(snap) as im:
        assert im.size == plots.SNAPSHOT_SIZE
    assert cli.main(["snapshot", str(run_file), "--out", str(snap)]) == 2  # exists, no --overwrite
    assert cli.main(["plot", str(run_file), "--out", str(tmp_path / "plot.jpg")]) == 2  # unknown extension
    assert cli.main(["movie", str(run_file), str(tmp_path / "movie.avi")]) == 2
    assert cli.main(["plot", str(tmp_path / "missing.h5")]) == 2


def test_colour_scale_is_fixed_across_frames_and_flat_sheets_say_so(run_file):
    """Every frame of a run is coloured on one scale: the run's largest displacement from the
    rest plane, never below the floor; a frame flatter than FLAT_WITHIN is called flat in its title."""
    from warpsheet.io.runfile import load_run, read_scene

    run = load_run(run_file)
    largest = max(np.abs(run_y - run_y.mean()).max() for run_y in run.positions[:, :, 1])
    assert plots.displacement_scale(run_file) == max(largest, plots.DISPLACEMENT_FLOOR)
    scene = read_scene(run_file)
    flat = run.reference.copy()
    flat[:, 1] = 1e-4 * np.sin(flat[:, 0])
    assert "flat to within" in plots._frame_title(scene, 0.0, 1.0, flat, run.triangles)
    bent = run.reference.copy()
    bent[:, 1] = 0.3 * bent[:, 0] ** 2
    assert "flat to within" not in plots._frame_title(scene, 0.0, 1.0, bent, run.triangles)


def taco(n=6):
    """A disc folded about the stretching axis z into a deep U (bottom at y = 0, rims up)."""
    mesh = ws.disc(n)
    x = mesh.vertices.copy()
    theta = 3.0 * x[:, 0]
    x[:, 0], x[:, 1] = np.sin(theta) / 3.0, (1.0 - np.cos(theta)) / 3.0
    return mesh, x


def test_a_taco_is_coloured_by_its_depth_not_split_in_two_halves():
    """The colour is y less the mean y (the rest plane is x-z): both halves of a taco alike,
    its rims at one end of the scale and its bottom at the other. The distance from the
    folded sheet's own best-fit plane (a vertical plane here) split it into two halves."""
    from warpsheet.io.usd import out_of_plane_displacement

    mesh, x = taco()
    left, right = mesh.vertices[:, 0] < -0.3, mesh.vertices[:, 0] > 0.3
    old = out_of_plane_displacement(x)
    assert np.all(old[left] < 0) and np.all(old[right] > 0)  # the picture this replaces
    d = plots.rest_plane_displacement(x)
    np.testing.assert_allclose(d, x[:, 1] - x[:, 1].mean())
    mirror = np.array([np.argmin(np.linalg.norm(mesh.vertices - v * [-1, 1, 1], axis=1)) for v in mesh.vertices])
    np.testing.assert_allclose(d, d[mirror], atol=1e-12)  # the two halves have the same colours
    assert d[np.abs(mesh.vertices[:, 0]) < 1e-9].max() < 0 < d[np.abs(mesh.vertices[:, 0]) > 0.9].min()


def test_the_top_view_of_a_taco_is_light_enough_to_read():
    """Down the stretching axis most of a taco is seen edge-on; lit from the line of sight it
    was near black (median brightest channel 81 of 255). The oblique light keeps it above 130."""
    mesh, x = taco()
    fig = plots._figure((800, 400), 100)
    axes = fig.subplots(1, 2)
    d = plots.rest_plane_displacement(x)
    plots.draw_views(axes, x, mesh.triangles, plots._limits(x[None]), scale=float(np.abs(d).max()))
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(np.float64)
    box = axes[0].get_window_extent()
    height = rgb.shape[0]
    panel = rgb[int(height - box.y1) + 3 : int(height - box.y0) - 3, int(box.x0) + 3 : int(box.x1) - 3]
    sheet = panel.max(axis=2) < 250
    assert sheet.sum() > 1000
    assert np.median(panel[sheet].max(axis=1)) > 130


def test_the_colour_bar_says_what_the_colour_is(run_file, tmp_path):
    fig = plots._figure((800, 400), 100)
    axes = fig.subplots(1, 2)
    plots.colour_bar(fig, axes, 0.3)
    label = fig.axes[-1].get_ylabel()
    assert label == plots.COLOUR_LABEL and "rest plane x-z" in label and "y - mean(y)" in label

"""docs/scene-reference.md, made from the fields of `Scene` and `MeshSpec`.

Each field's meaning, unit and range live in its metadata in `warpsheet/core/scene.py`;
this module lays them out as the site's reference page, so the page cannot drift from the
code. `python -m warpsheet.core.scene_reference` rewrites the page;
tests/core/test_scene_reference.py fails when the committed page is stale.
"""

from __future__ import annotations

import sys
from pathlib import Path

from warpsheet.core.scene import MeshSpec, Scene, field_docs

PAGE = Path(__file__).resolve().parents[2] / "docs" / "scene-reference.md"

HEADER = """\
# Scene reference

<!-- Made by `python -m warpsheet.core.scene_reference` from the fields of Scene and
MeshSpec (warpsheet/core/scene.py); edit the fields' metadata there, not this page. -->

A scene is every input of a run: the sheet, the flow, the integrator and the run's limits.
It is a TOML file, `ws.Scene(...)` in Python (`help(ws.Scene)` lists the same fields), or
`--set KEY=VALUE` on the command line (`--set kb=inf --set mesh.n=12`, values in TOML
syntax). Every key is optional and validated: a value outside its range is refused with
one line naming the field (exit code 2), before any compute.
`warpsheet run --show-scene [SCENE.toml] [--set ...]` prints the full scene that would
run. The model behind the fields: [physics and units](physics.md).

```toml
ca = 0.25          # capillary number = strain rate
kb = 1e-3          # bending parameter K_B/(a^2 G); inf = stiff, flat sheet
c = 0.0            # Yeoh hardening; 0 = neo-Hookean
flow = "uniaxial"
strain = 20.0
seed = 1
[mesh]
n = 20             # the diamond disc of 2n^2 + 2n + 1 = 841 nodes; or file = "sheet.obj"
```

Units: lengths in the disc radius a, energies in G a^2 (G the in-plane modulus), time as
strain (time times rate); unit 1 is dimensionless. Ranges: `[` and `]` include the end,
`(` and `)` leave it out.
"""

FOOTER = """
Paths in a scene file (`mesh.file`, the file of `initial`) are relative to that file; in
`--set`, to the working directory. The main job (`warpsheet run` without a scene file) is
an embedded scene that differs from these defaults: `warpsheet run --show-scene` prints it.
"""


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _table(rows: list[dict], prefix: str = "") -> list[str]:
    out = ["| key | meaning | unit | default | range |", "|---|---|---|---|---|"]
    for row in rows:
        out.append(
            "| "
            + " | ".join(
                [
                    f"`{prefix}{row['name']}`",
                    _cell(row["doc"]),
                    _cell(row["unit"]),
                    f"`{row['default']}`" if row["default"] != "[mesh] table" else "[mesh] table",
                    _cell(row["range"]),
                ]
            )
            + " |"
        )
    return out


def markdown() -> str:
    """The whole page."""
    lines = [
        HEADER,
        "## Scene",
        "",
        *_table(field_docs(Scene)),
        "",
        "## The `[mesh]` table",
        "",
        "A built-in disc (`n`, `family`, `seed`) or a mesh `file`; `angle` turns either. "
        "The families compared: [meshes](reports/meshes.md).",
        "",
        *_table(field_docs(MeshSpec), prefix="mesh."),
        "",
        FOOTER.strip(),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """Rewrite the page, or with --check exit 1 when it is stale."""
    text = markdown()
    if "--check" in argv:
        if PAGE.read_text() != text:
            print(f"{PAGE} is stale: run python -m warpsheet.core.scene_reference", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Draw docs/architecture.png: markercli's and sim's modules and who imports whom.

The graph is read from the code (grimp, the import graph library behind import-linter), so the
picture cannot drift from the code: re-run this after moving modules. Packages of many small
modules (markercli.cli, markercli.config, markercli.mavlink, markercli.sweep) are drawn as one box each; the
helpers everything uses (errors, fileio, outputs, frames, geodesy) are left out to keep the
arrows readable and named in the caption instead. Needs Graphviz's `dot` on the PATH.

    python docs/module_graph.py            # writes docs/architecture.png
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "architecture.png"
GROUPED = ("markercli.cli", "markercli.config", "markercli.mavlink", "markercli.sweep")
EVERYWHERE = ("markercli.errors", "markercli.fileio", "markercli.outputs", "markercli.frames",
              "markercli.geodesy", "markercli", "sim", "markercli.examples")
LAYERS = {  # box colour by layer
    "cli": "#fde2c4", "mission": "#d6eaf8", "vision": "#d5f5e3", "mavlink": "#e8daef",
    "sim": "#f2f3f4", "data": "#fcf3cf",
}


#: the simulator's modules drawn as four boxes: its world.yaml schema, the harness the CLI calls, the camera,
#: the vehicle
SIM_GROUPS = {"sim.config": "sim.config (world.yaml schema)",
              "sim.runner": "sim harness (runner, lockstep)", "sim.lockstep": "sim harness (runner, lockstep)",
              "sim.camera": "sim camera (camera, world, render)", "sim.world": "sim camera (camera, world, render)",
              "sim.render_fast": "sim camera (camera, world, render)", "sim.textures": "sim camera (camera, world, render)"}
SIM_VEHICLE = "sim vehicle (autopilot, control, dynamics, MAVLink endpoint)"


def _node(module: str) -> str:
    for g in GROUPED:
        if module == g or module.startswith(g + "."):
            return g
    if module.startswith("sim."):
        return SIM_GROUPS.get(module, SIM_VEHICLE)
    return module


def _layer(node: str) -> str:
    if node.startswith("sim"):
        return "sim"
    name = node.split(".", 1)[1] if "." in node else node
    if name.startswith("cli"):
        return "cli"
    if name in ("fly", "mission_controller", "missions", "flight_log", "flight_plot", "sim_truth", "sweep",
                "vehicle_state", "frame_sources", "fly_outputs", "flight_record"):
        return "mission"
    if name.startswith("mavlink") or name == "vehicle_clock":
        return "mavlink"
    if name in ("detect", "backends", "pyramid", "search_scale", "pose", "ippe", "boards", "detection",
                "apriltag_lib", "dictionaries", "annotate", "sources", "image_header", "calibrate", "calib_report",
                "gen_markers", "geolocate"):
        return "vision"
    return "data"


def edges() -> set[tuple[str, str]]:
    sys.path.insert(0, str(ROOT))
    graph = grimp.build_graph("markercli", "sim")
    found = set()
    for importer in graph.modules:
        for imported in graph.find_modules_directly_imported_by(importer):
            a, b = _node(importer), _node(imported)
            if a != b and a not in EVERYWHERE and b not in EVERYWHERE and imported.split(".")[0] in ("markercli", "sim"):
                found.add((a, b))
    return found


def dot_source(found: set[tuple[str, str]]) -> str:
    nodes = sorted({n for e in found for n in e})
    lines = ["digraph markercli {", '  rankdir=LR; splines=true; nodesep=0.25; ranksep=0.9;',
             '  node [shape=box, style="rounded,filled", fontname="Helvetica", fontsize=11];',
             '  edge [color="#555555", arrowsize=0.6];',
             '  labelloc=b; fontname="Helvetica"; fontsize=10;',
             '  label="arrow: imports. Not drawn: errors, fileio, outputs, frames, geodesy (used everywhere).'
             ' Boxes: orange CLI, blue mission, green vision, purple MAVLink, grey simulator, yellow config/data";']
    for n in nodes:
        label = n + (".*" if n in GROUPED else "")
        label = label.replace(" (", "\\n(")
        lines.append(f'  "{n}" [label="{label}", fillcolor="{LAYERS[_layer(n)]}"];')
    for a, b in sorted(found):
        lines.append(f'  "{a}" -> "{b}";')
    lines.append("}")
    return "\n".join(lines)


def main() -> None:
    dot = shutil.which("dot")
    if dot is None:
        raise SystemExit("needs Graphviz's dot (apt-get install graphviz)")
    src = dot_source(edges())
    tmp = OUT.with_suffix(".png.tmp")
    subprocess.run([dot, "-Tpng", "-Gdpi=110", "-o", str(tmp)], input=src, text=True, check=True)
    tmp.replace(OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

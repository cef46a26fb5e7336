"""Render docs/figures/ovito-dense500.png, the OVITO view of the getting-started page.

    gran export data/dense_500.h5 --format lammps-dump --out dense.dump
    python docs/figures/render_ovito.py dense.dump docs/figures/ovito-dense500.png

Needs `pip install ovito` (its Tachyon renderer, headless; OVITO 3.17 also needs a Vulkan
loader: `apt-get install mesa-vulkan-drivers libvulkan1` gives a software one).
Not run by the site build.
"""

import sys

from ovito.io import import_file
from ovito.modifiers import ColorCodingModifier
from ovito.vis import TachyonRenderer, TextLabelOverlay, Viewport

dump, png = sys.argv[1], sys.argv[2]
pipeline = import_file(dump)
pipeline.modifiers.append(ColorCodingModifier(property="Position.Z"))
pipeline.add_to_scene()
vp = Viewport(type=Viewport.Type.Perspective, camera_dir=(-1, -0.6, -0.5))
vp.zoom_all()
for k, line in enumerate(
    [
        "dense_500.h5: 500 glass beads (d = 1 mm) at 100 kPa",
        "LAMMPS dump opened in OVITO; colour: height z",
    ]
):
    vp.overlays.append(
        TextLabelOverlay(
            text=line,
            font_size=0.04,
            text_color=(0, 0, 0),
            alignment=0x0020 | 0x0001,
            offset_y=-0.06 * k,
        )
    )
vp.render_image(
    size=(560, 440),
    filename=png,
    background=(1, 1, 1),
    renderer=TachyonRenderer(ambient_occlusion=False),
)

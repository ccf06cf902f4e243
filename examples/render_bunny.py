"""Render the bundled Stanford bunny: Phong-shaded, soft silhouette, depth, Gaussian splats.

Run: ``python examples/render_bunny.py [--size 256] [--out runs/render_bunny.png]`` (the docs'
figure is ``--out docs/images/render_bunny.png``)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

import torchcam3d  # noqa: E402
from torchcam3d.cameras import PinholeCamera  # noqa: E402
from torchcam3d.io.mesh import load_mesh  # noqa: E402
from torchcam3d.render import (  # noqa: E402
    PointLights,
    rasterize_mesh,
    render_mesh,
    render_points,
    sigma_from_ndc,
    soft_silhouette,
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--out", type=Path, default=Path("runs/render_bunny.png"))
    ap.add_argument("--splats", type=int, default=30_000)
    args = ap.parse_args(argv)
    mesh = load_mesh(Path(torchcam3d.__file__).parent / "data" / "bunny.ply")
    verts = (mesh.verts - mesh.verts.mean(0)) / 0.16  # about unit size, +y up
    faces = mesh.faces
    S = args.size
    cam = PinholeCamera.look_at([0.0, 0.1, 2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], fov=40.0,
                                height=S, width=S)
    lights = PointLights(torch.tensor([1.5, 2.0, 3.0]), ambient=(0.25,) * 3, diffuse=(0.7,) * 3,
                         specular=(0.3,) * 3)
    colors = torch.tensor([0.85, 0.65, 0.45]).expand(verts.shape[0], 3)
    shaded = render_mesh(cam, verts, faces, colors=colors, lights=lights, background=1.0)
    sigma = sigma_from_ndc(1e-4, S, S)
    frags = rasterize_mesh(cam, verts, faces, faces_per_pixel=8, blur_sigma=sigma,
                           order="distance")
    silhouette = soft_silhouette(frags, sigma=sigma)
    depth = shaded.depth[0].masked_fill(shaded.alpha[0] == 0, float("nan"))
    g = torch.Generator().manual_seed(0)
    n = args.splats
    f = faces[torch.randint(0, faces.shape[0], (n,), generator=g)]
    w = torch.rand(n, 3, generator=g)
    pts = (verts[f] * (w / w.sum(-1, keepdim=True))[..., None]).sum(1)
    rgb = (pts - pts.min(0).values) / (pts.max(0).values - pts.min(0).values)
    splats = render_points(cam, pts, rgb, radius=0.008, opacities=torch.full((n,), 0.8),
                           background=1.0)
    panels = [
        ("Phong shaded (hard)", shaded.image[0].permute(1, 2, 0).clamp(0, 1), None),
        ("soft silhouette, sigma = 1e-4 NDC$^2$", silhouette[0], "gray"),
        ("depth (camera z)", depth, "viridis"),
        (f"{n} Gaussian splats", splats.image[0].permute(1, 2, 0).clamp(0, 1), None),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.4))
    for ax, (title, img, cmap) in zip(axes, panels, strict=True):
        im = ax.imshow(img.detach().numpy(), cmap=cmap)
        ax.set_title(title)
        ax.axis("off")
        if title.startswith("depth"):
            fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return args.out


if __name__ == "__main__":
    main()

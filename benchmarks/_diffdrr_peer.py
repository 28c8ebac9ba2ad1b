"""DiffDRR peer for benchmarks/registration.py (runs in the peer environment: torch + diffdrr, no carmnav).

Input: argv[1] = path of an .npz written by the benchmark: X-ray log images at 128^2, one per case, in carmnav's
pixel convention; their detector parameters and tracker_from_source; the true and initial tracker_from_ct; the
target points in CT mm; the CT path. The CT is read by DiffDRR (torchio, RAS+) with no reorientation or centring,
so its world frame is the CT frame; the camera pose is ``ct_from_source = inv(tracker_from_ct) @
tracker_from_source`` and DiffDRR's image rows run opposite to carmnav's (flipped here). Registration as in
DiffDRR's tutorial: Adam on axis-angle rotation and translation (about the target centre), loss 1 - mean(global
NCC, 13 px patch NCC); renderer as asked (Siddon, DiffDRR's default, or trilinear). Prints one JSON line: per case
final mTRE (mm), time (s), iterations, and DiffDRR's NCC with the first X-ray at the true pose (geometry check).
"""

import json
import sys
import time

import numpy as np
import torch
from diffdrr.data import read
from diffdrr.drr import DRR
from diffdrr.pose import convert


def ncc(a, b, eps=1e-5):
    a = (a - a.mean(dim=(-2, -1), keepdim=True)) / (a.std(dim=(-2, -1), keepdim=True) + eps)
    b = (b - b.mean(dim=(-2, -1), keepdim=True)) / (b.std(dim=(-2, -1), keepdim=True) + eps)
    return (a * b).mean(dim=(-2, -1))


def patch_ncc(a, b, p=13):
    h, w = a.shape[-2] // p * p, a.shape[-1] // p * p
    a = a[..., :h, :w].unfold(-2, p, p).unfold(-2, p, p)
    b = b[..., :h, :w].unfold(-2, p, p).unfold(-2, p, p)
    return ncc(a, b).mean(dim=(-2, -1))


def rodrigues(w):
    th = torch.sqrt((w * w).sum() + 1e-18)
    k = w / th
    kx = torch.zeros(3, 3, dtype=w.dtype)
    kx[0, 1], kx[0, 2], kx[1, 0], kx[1, 2], kx[2, 0], kx[2, 1] = -k[2], k[1], k[2], -k[0], -k[1], k[0]
    return torch.eye(3, dtype=w.dtype) + torch.sin(th) * kx + (1 - torch.cos(th)) * kx @ kx


def main():
    d = np.load(sys.argv[1])
    torch.set_num_threads(int(d["threads"]))
    subject = read(str(d["ct_path"]), orientation=None, center_volume=False)
    rows, cols = (int(x) for x in d["size_px"])
    sr, sc = (float(x) for x in d["pixel_spacing_mm"])
    drr = DRR(subject, sdd=float(d["sdd_mm"]), height=rows, width=cols, delx=sc, dely=sr,
              reverse_x_axis=False, renderer=str(d["renderer"]))
    targets = [torch.tensor(np.flipud(x).copy(), dtype=torch.float32)[None, None] for x in d["xrays"]]
    t_src = d["tracker_from_source"]
    pts = d["target_ct"]
    c_ct = torch.tensor(pts.mean(axis=0), dtype=torch.float32)

    def render(m):
        return drr(convert(m[None], parameterization="matrix"))

    def ct_from_source(tracker_from_ct):
        return torch.tensor(np.linalg.inv(tracker_from_ct) @ t_src, dtype=torch.float32)

    truth = d["truth"]
    with torch.no_grad():
        ncc_true = float(ncc(render(ct_from_source(truth)), targets[0]).item())
    out = []
    for init, target in zip(d["inits"], targets, strict=True):
        m0 = ct_from_source(init)
        w = torch.zeros(3, requires_grad=True)
        t = torch.zeros(3, requires_grad=True)
        opt = torch.optim.Adam([{"params": [w], "lr": 5e-3}, {"params": [t], "lr": 1.0}])
        t0 = time.perf_counter()
        best = None
        n_iter = int(d["iterations"])
        for _ in range(n_iter):
            opt.zero_grad()
            r = rodrigues(w)
            e = torch.eye(4)
            e[:3, :3] = r
            e[:3, 3] = c_ct - r @ c_ct + t
            m = e @ m0
            img = render(m)
            loss = 1 - 0.5 * (ncc(img, target) + patch_ncc(img, target)).mean()
            loss.backward()
            opt.step()
            if best is None or loss.item() < best[0]:
                best = (loss.item(), m.detach().double().numpy())
        elapsed = time.perf_counter() - t0
        est = t_src @ np.linalg.inv(best[1])
        a = pts @ est[:3, :3].T + est[:3, 3]
        b = pts @ truth[:3, :3].T + truth[:3, 3]
        out.append({"mtre_mm": float(np.linalg.norm(a - b, axis=1).mean()), "time_s": elapsed, "iterations": n_iter,
                    "loss": best[0]})
    print(json.dumps({"cases": out, "ncc_at_truth": ncc_true}))


if __name__ == "__main__":
    main()

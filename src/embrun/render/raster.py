"""A small z-buffered software rasteriser in numpy: sphere sprites, triangles, lines.

Every primitive is turned into fragments (pixel index, depth, colour) by vectorised
numpy; :meth:`Canvas.composite` keeps, per pixel, the nearest fragment (z-buffer:
``np.minimum.at`` on the depth buffer, then the fragments that equal it win).
Particles are shaded sphere impostors (Lambert on the sphere normal of each sprite
pixel, depth = sphere front), triangles are flat Lambert-shaded with perspective-
correct depth, lines are one-pixel depth-tested samples.
"""

from __future__ import annotations

import numpy as np

from embrun.render.camera import NEAR, Camera

AMBIENT, DIFFUSE = 0.35, 0.65
MAX_FRAGMENTS = 4_000_000  # per batch, bounds memory


class Canvas:
    def __init__(self, background: np.ndarray) -> None:
        self.height, self.width = background.shape[:2]
        self.rgb = background.reshape(-1, 3).astype(np.float32).copy()
        self.depth = np.full(self.height * self.width, np.inf)

    def image(self) -> np.ndarray:
        """(H, W, 3) uint8."""
        img = np.clip(self.rgb, 0.0, 1.0).reshape(self.height, self.width, 3)
        return (img * 255.0 + 0.5).astype(np.uint8)

    def composite(self, x: np.ndarray, y: np.ndarray, depth: np.ndarray, rgb: np.ndarray) -> None:
        """Fragments at integer pixels (x, y) with depth and colour (N, 3): nearest wins."""
        ok = (x >= 0) & (x < self.width) & (y >= 0) & (y < self.height) & (depth > NEAR)
        pix = (y[ok] * self.width + x[ok]).astype(np.int64)
        depth, rgb = depth[ok], rgb[ok]
        if len(pix) == 0:
            return
        np.minimum.at(self.depth, pix, depth)
        win = depth <= self.depth[pix]
        self.rgb[pix[win]] = rgb[win]

    # -- particles ---------------------------------------------------------------------
    def spheres(self, cam: Camera, centers: np.ndarray, radius: float | np.ndarray, colors: np.ndarray,
                light_view: np.ndarray) -> None:
        """Shaded sphere sprites of world radius ``radius`` (one for all, or (N,) per sphere;
        colours (N, 3) in 0..1)."""
        px, py, z = cam.project(centers)
        front = z > NEAR
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), front.shape)[front]
        px, py, z, colors = px[front], py[front], z[front], colors[front]
        if len(z) == 0:
            return
        rpx = np.maximum(cam.focal_px * radius / z, 0.7)
        # sprites of similar size in one batch so that the stamp is not oversized
        size_class = np.ceil(np.log2(np.maximum(rpx, 1.0))).astype(int)
        for c in np.unique(size_class):
            sel = np.flatnonzero(size_class == c)
            half = int(np.ceil(2.0**c))
            offs = np.arange(-half, half + 1)
            ox, oy = (a.ravel() for a in np.meshgrid(offs, offs))
            step = max(1, MAX_FRAGMENTS // len(ox))
            for s in range(0, len(sel), step):
                idx = sel[s : s + step]
                cx, cy = np.floor(px[idx]), np.floor(py[idx])
                fx = cx[:, None] + ox[None, :]
                fy = cy[:, None] + oy[None, :]
                dx = (fx + 0.5 - px[idx, None]) / rpx[idx, None]
                dy = (fy + 0.5 - py[idx, None]) / rpx[idx, None]
                d2 = dx * dx + dy * dy
                inside = d2 <= 1.0
                nz = np.sqrt(np.clip(1.0 - d2, 0.0, 1.0))
                lam = np.clip(dx * light_view[0] - dy * light_view[1] + nz * light_view[2], 0, 1)
                shade = AMBIENT + DIFFUSE * lam + 0.25 * lam**24  # + a small highlight
                depth = z[idx, None] - radius[idx, None] * nz
                rows = np.broadcast_to(np.arange(len(idx))[:, None], inside.shape)[inside]
                self.composite(fx[inside].astype(np.int64), fy[inside].astype(np.int64),
                               depth[inside], colors[idx][rows] * shade[inside][:, None])

    # -- triangles ---------------------------------------------------------------------
    def triangles(self, cam: Camera, vertices: np.ndarray, tris: np.ndarray, color,
                  light_world: np.ndarray) -> None:
        """Flat Lambert-shaded triangles (two-sided) of one colour."""
        if len(tris) == 0:
            return
        v = np.asarray(vertices, dtype=np.float64)
        t = np.asarray(tris, dtype=np.int64)
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        shade = AMBIENT + DIFFUSE * np.abs(n @ light_world)
        rgb = shade[:, None] * np.asarray(color, dtype=np.float64)[None, :]
        px, py, z = cam.project(v)
        X, Y, Z = px[t], py[t], z[t]                       # (T, 3) each
        keep = np.all(Z > NEAR, axis=1)
        area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
        keep &= np.abs(area) > 1e-12
        x0, x1 = np.floor(X.min(axis=1)), np.ceil(X.max(axis=1))
        y0, y1 = np.floor(Y.min(axis=1)), np.ceil(Y.max(axis=1))
        keep &= (x1 >= 0) & (x0 < self.width) & (y1 >= 0) & (y0 < self.height)
        extent = np.maximum(x1 - x0, y1 - y0) + 1
        for s in (2, 4, 8, 16, 32, 64):
            lo_s = s // 2 if s > 2 else 0
            sel = np.flatnonzero(keep & (extent > lo_s) & (extent <= s))
            if len(sel):
                self._tri_batch(sel, s, X, Y, Z, area, x0, y0, rgb)
        for i in np.flatnonzero(keep & (extent > 64)):   # few large ones, e.g. obstacles
            xa, xb = max(x0[i], 0), min(x1[i], self.width - 1)
            ya, yb = max(y0[i], 0), min(y1[i], self.height - 1)
            gx, gy = np.meshgrid(np.arange(xa, xb + 1), np.arange(ya, yb + 1))
            self._tri_fragments(np.array([i]), gx.ravel()[None, :], gy.ravel()[None, :],
                                X, Y, Z, area, rgb)

    def _tri_batch(self, sel, s, X, Y, Z, area, x0, y0, rgb) -> None:
        o = np.arange(s)
        ox, oy = (a.ravel() for a in np.meshgrid(o, o))
        step = max(1, MAX_FRAGMENTS // len(ox))
        for k in range(0, len(sel), step):
            idx = sel[k : k + step]
            self._tri_fragments(idx, x0[idx, None] + ox[None, :], y0[idx, None] + oy[None, :],
                                X, Y, Z, area, rgb)

    def _tri_fragments(self, idx, fx, fy, X, Y, Z, area, rgb) -> None:
        """Edge functions at pixel centres (fx, fy: (len(idx), P)); inside -> fragments."""
        cx, cy = fx + 0.5, fy + 0.5
        Xi, Yi = X[idx], Y[idx]
        w = []
        for a, b in ((1, 2), (2, 0), (0, 1)):
            w.append(((Xi[:, b, None] - Xi[:, a, None]) * (cy - Yi[:, a, None])
                      - (Yi[:, b, None] - Yi[:, a, None]) * (cx - Xi[:, a, None]))
                     / area[idx, None])
        w0, w1, w2 = w
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        if not inside.any():
            return
        Zi = Z[idx]
        inv_z = w0 / Zi[:, 0, None] + w1 / Zi[:, 1, None] + w2 / Zi[:, 2, None]
        rows = np.broadcast_to(np.arange(len(idx))[:, None], inside.shape)[inside]
        self.composite(fx[inside].astype(np.int64), fy[inside].astype(np.int64),
                       1.0 / inv_z[inside], rgb[idx][rows])

    # -- lines -------------------------------------------------------------------------
    def lines(self, cam: Camera, a: np.ndarray, b: np.ndarray, color) -> None:
        """Depth-tested one-pixel lines from world points a[i] to b[i]."""
        xa, ya, za = cam.project(a)
        xb, yb, zb = cam.project(b)
        ok = (za > NEAR) & (zb > NEAR)
        xs, ys, zs = [], [], []
        for i in np.flatnonzero(ok):
            n = int(max(abs(xb[i] - xa[i]), abs(yb[i] - ya[i]), 1.0)) + 1
            t = np.linspace(0.0, 1.0, n)
            xs.append(xa[i] + t * (xb[i] - xa[i]))
            ys.append(ya[i] + t * (yb[i] - ya[i]))
            zs.append(1.0 / ((1 - t) / za[i] + t / zb[i]))
        if not xs:
            return
        x, y, z = np.concatenate(xs), np.concatenate(ys), np.concatenate(zs)
        rgb = np.broadcast_to(np.asarray(color, dtype=np.float64), (len(x), 3))
        self.composite(np.floor(x).astype(np.int64), np.floor(y).astype(np.int64), z, rgb)

"""The fluid list build and the boundary sums on the CPU, with native inner loops (cubic spline).

The same lists as ``fluid_neighbours._build_lists`` (same entries, same order; sums equal
up to rounding, tested), with its two inner loops written as native C++ snippets
(``wp.func_native``) because Warp's generated code leaves both scalar:

- :func:`scan_row`, the candidate scan of one row of cells: keeps the particles within
  the support (the particle itself left out) in the next slots of the list. Where the CPU
  has AVX-512 it tests 16 candidates at once and packs the hits with a compress (the
  store of a data-dependent count is what no compiler vectorises); elsewhere a branch-free
  scalar loop like the Warp one.
- :func:`cubic_list_sums`, over the packed list: the density summation, ``m_j grad W_ij``
  into the gradient planes, the alpha factor's sums and the velocity divergence, for the
  cubic spline (Monaghan 1992; ``kernels.kernel_w_dwr``), branch-free. Warp's version of
  this loop does not vectorise because the compiler cannot rule out that the gradient
  stores alias the position and mass loads; here the pointers are ``__restrict__`` and the
  loop is vectorised (gathers for x_j, v_j, m_j) on any SIMD CPU.
- :func:`cubic_boundary_row`, the boundary density and gradient sums over one row of
  boundary particles (``boundary._boundary_sums``), vectorised the same way.

The arrays are read through their ``data`` pointers: they must be contiguous (the
solver's own arrays are). CPU only: :class:`~embrun.sph.fluid_neighbours.FluidNeighbours`
and :class:`~embrun.sph.boundary.Boundary` run the Warp kernels on a GPU and for the other
smoothing kernels.
"""

from __future__ import annotations

import sys

import warp as wp

from embrun.launch.flags import REASSOCIATE
from embrun.neighbors import GridInfo, cell_coord, cell_index, nonneg, support_row_range
from embrun.param_groups import flatten_groups
from embrun.sph.kernel_params import BoundarySums, ListPlanes, ListSums
from embrun.sph.kernels import KERNEL_IDS, cubic_normalisation

wp.set_module_options({"cpu_compiler_flags": REASSOCIATE})

_available: bool | None = None


def available() -> bool:
    """Whether this module's native loops compile here (tried once, on first use). Where
    they do not (a compiler that refuses a builtin, say), the callers keep to the Warp
    kernels: the same lists, a slower build."""
    global _available
    if _available is None:
        try:
            wp.load_module(sys.modules[__name__], device="cpu")
            _available = True
        except Exception:  # noqa: BLE001 - any compile failure means: use the Warp kernels
            _available = False
    return _available


def applies(device: str, kind: int) -> bool:
    """Whether the native loops serve a build on ``device`` with smoothing kernel ``kind``:
    the CPU, the cubic spline, and a module that compiles."""
    return device == "cpu" and kind == KERNEL_IDS["cubic"] and available()


_SCAN_ROW = r"""
const float* X = (const float*)xf.data;
int* out = (int*)index.data + base;
const float px = xi[0], py = xi[1], pz = xi[2];
int h = hits;
int j = j0;
#if defined(__AVX512F__) && defined(__AVX512DQ__) && !defined(__CUDA_ARCH__)
typedef float v16f __attribute__((vector_size(64)));
typedef int v16i __attribute__((vector_size(64)));
const v16i lane = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15};
const v16f zero = {0};
for (; simd && j < j1; j += 16) {
    // 16 candidates j .. j + 15 (fewer at the row's end: masked loads, nothing read past it)
    const int rem = j1 - j;
    const unsigned long long live = (1ull << (rem >= 16 ? 48 : 3 * rem)) - 1;
    const float* q = X + 3 * j;
    const v16f a = __builtin_ia32_loadups512_mask(q, zero, (unsigned short)live);
    const v16f b = __builtin_ia32_loadups512_mask(q + 16, zero, (unsigned short)(live >> 16));
    const v16f c = __builtin_ia32_loadups512_mask(q + 32, zero, (unsigned short)(live >> 32));
    // x, y, z of the 16 interleaved vec3s
    const v16f xab = __builtin_shufflevector(a, b, 0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, -1, -1, -1, -1, -1);
    const v16f yab = __builtin_shufflevector(a, b, 1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, -1, -1, -1, -1, -1);
    const v16f zab = __builtin_shufflevector(a, b, 2, 5, 8, 11, 14, 17, 20, 23, 26, 29, -1, -1, -1, -1, -1, -1);
    const v16f dx = __builtin_shufflevector(xab, c, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 17, 20, 23, 26, 29) - px;
    const v16f dy = __builtin_shufflevector(yab, c, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 18, 21, 24, 27, 30) - py;
    const v16f dz = __builtin_shufflevector(zab, c, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 19, 22, 25, 28, 31) - pz;
    const v16i idx = lane + j;
    const v16i hit = (dx * dx + dy * dy + dz * dz < H2) & (idx != i);
    const unsigned short mask = (unsigned short)__builtin_ia32_cvtd2mask512(hit)
                                & (unsigned short)((1u << (rem >= 16 ? 16 : rem)) - 1);
    const int found = __builtin_popcount(mask);
    const int room = cap - h;  // never write past the particle's own slots
    if (room > 0) {
        const v16i packed = __builtin_ia32_compresssi512_mask(idx, idx, mask);
        const int kept = found < room ? found : room;
        __builtin_ia32_storedqusi512_mask(out + h, packed, (unsigned short)((1u << kept) - 1));
    }
    h += found;
}
#endif
const int last = cap - 1;
for (; j < j1; ++j) {
    const float dx = X[3 * j] - px, dy = X[3 * j + 1] - py, dz = X[3 * j + 2] - pz;
    out[h < last ? h : last] = j;  // a miss is overwritten by the next candidate
    h += (dx * dx + dy * dy + dz * dz < H2 && j != i) ? 1 : 0;
}
return h;
"""


@wp.func_native(_SCAN_ROW)
def scan_row(
    xf: wp.array(dtype=float),
    j0: int,
    j1: int,
    i: int,
    xi: wp.vec3,
    H2: float,
    index: wp.array(dtype=wp.int32),
    base: int,
    cap: int,
    hits: int,
    simd: int,
) -> int:
    """Append the candidates j0 <= j < j1 with |x_i - x_j|^2 < H2, j != i, to particle i's
    list (slots base .. base + cap - 1, after its first ``hits``); returns the new count of
    hits, all of them, even those that did not fit. ``simd`` 0 takes the scalar loop even
    where AVX-512 is there (for tests)."""
    ...


# the cubic spline of support H (kernels.kernel_w_dwr), branch-free: its constants (the
# normalisation from kernels.py, printed with the 9 digits that give the float32 back), then
# per pair, from r2 = |x_ij|^2, W(r) in w and W'(r) / r in dwr (0 at r = 0)
_CUBIC_CONSTANTS = f"""
const float inv_h = 1.0f / H;
const float s = {float(cubic_normalisation()):.9e}f * inv_h * inv_h * inv_h;
const float c_in = 6.0f * s * inv_h * inv_h, c_out = -6.0f * s * inv_h;
const float tiny = 1.0e-18f * H * H;
"""
_CUBIC_PAIR = r"""
    const float r = __builtin_sqrtf(r2 > tiny ? r2 : tiny);
    const float q = r * inv_h, t = 1.0f - q;
    const bool inner = q <= 0.5f;
    const float w = inner ? s * (6.0f * q * q * q - 6.0f * q * q + 1.0f) : 2.0f * s * t * t * t;
    const float dwr = r2 > tiny ? (inner ? c_in * (3.0f * q - 2.0f) : c_out * t * t / r) : 0.0f;
"""

_CUBIC_SUMS = r"""
const float* __restrict__ X = (const float*)xf.data;
const float* __restrict__ V = (const float*)vf.data;
const float* __restrict__ M = (const float*)mass.data;
const int* __restrict__ J = (const int*)index.data;
float* __restrict__ GX = (float*)gx.data;
float* __restrict__ GY = (float*)gy.data;
float* __restrict__ GZ = (float*)gz.data;
const float x0 = X[3 * i], x1 = X[3 * i + 1], x2 = X[3 * i + 2];
const float v0 = V[3 * i], v1 = V[3 * i + 1], v2 = V[3 * i + 2];
""" + _CUBIC_CONSTANTS + r"""
const float mi = M[i];
float d = mi * s;  // density summation, self term W(0) = s
float sx = 0.0f, sy = 0.0f, sz = 0.0f, sq = 0.0f, dv = 0.0f;
const int end = base + n;
#pragma clang loop vectorize(assume_safety)
for (int p = base; p < end; ++p) {
    const int j = J[p];
    const float dx = x0 - X[3 * j], dy = x1 - X[3 * j + 1], dz = x2 - X[3 * j + 2];
    const float r2 = dx * dx + dy * dy + dz * dz;
""" + _CUBIC_PAIR + r"""
    const float mj = M[j];
    d += mj * w;
    const float f = mj * dwr;  // m_j grad W_ij = f x_ij
    const float ax = f * dx, ay = f * dy, az = f * dz;
    sx += ax; sy += ay; sz += az;
    sq += f * dwr * r2;  // m_j |grad W_ij|^2
    dv += ax * (v0 - V[3 * j]) + ay * (v1 - V[3 * j + 1]) + az * (v2 - V[3 * j + 2]);
    GX[p] = ax; GY[p] = ay; GZ[p] = az;
}
((float*)rho.data)[i] = d;
((wp::vec3*)grad_sum.data)[i] = wp::vec3(sx, sy, sz);
((float*)grad_sq.data)[i] = mi * sq;
((float*)divergence.data)[i] = dv;
"""


@wp.func_native(_CUBIC_SUMS)
def cubic_list_sums(
    i: int,
    base: int,
    n: int,
    xf: wp.array(dtype=float),
    vf: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    H: float,
    index: wp.array(dtype=wp.int32),
    gx: wp.array(dtype=float),
    gy: wp.array(dtype=float),
    gz: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    grad_sum: wp.array(dtype=wp.vec3),
    grad_sq: wp.array(dtype=float),
    divergence: wp.array(dtype=float),
):
    """Over particle i's n list entries from slot ``base``: rho_i = sum_j m_j W_ij (self
    included), m_j grad W_ij into gx, gy, gz, grad_sum_i = sum_j m_j grad W_ij, grad_sq_i =
    sum_j m_i m_j |grad W_ij|^2 and divergence_i = sum_j m_j (v_i - v_j) . grad W_ij."""
    ...


@wp.kernel
@flatten_groups
def build_cubic_lists(
    start: int,
    x: wp.array(dtype=wp.vec3),
    xf: wp.array(dtype=float),
    vf: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    grid: GridInfo,
    H: float,
    capacity: int,
    lists: ListPlanes,
    sums: ListSums,
    divergence: wp.array(dtype=float),
    simd: int,
):
    # fluid_neighbours._build_lists for the cubic spline, with native inner loops
    i = wp.tid() + start
    xi = x[i]
    c = cell_coord(xi, grid)
    base = nonneg(i * capacity)
    hits = wp.int32(0)
    for row in range(9):
        slots = support_row_range(xi, c, row, grid, H)
        hits = scan_row(xf, slots[0], slots[1], i, xi, H * H, lists.index, base, capacity, hits, simd)
    n = wp.min(hits, capacity)
    cubic_list_sums(i, base, n, xf, vf, mass, H, lists.index, lists.gx, lists.gy, lists.gz, sums.rho, sums.grad_sum,
                    sums.grad_sq, divergence)
    lists.count[i] = n
    sums.total[i] = hits


_CUBIC_BOUNDARY_ROW = r"""
const float* __restrict__ X = (const float*)xbf.data;
const float* __restrict__ P = (const float*)psi.data;
const float px = xi[0], py = xi[1], pz = xi[2];
""" + _CUBIC_CONSTANTS + r"""
const float H2 = H * H;
float d = 0.0f, sx = 0.0f, sy = 0.0f, sz = 0.0f;
int found = 0;
#pragma clang loop vectorize(assume_safety)
for (int k = j0; k < j1; ++k) {
    const float dx = px - X[3 * k], dy = py - X[3 * k + 1], dz = pz - X[3 * k + 2];
    const float r2 = dx * dx + dy * dy + dz * dz;
    const bool hit = r2 < H2;
""" + _CUBIC_PAIR + r"""
    const float ps = hit ? P[k] : 0.0f;
    d += ps * w;
    const float f = ps * dwr;
    sx += f * dx; sy += f * dy; sz += f * dz;
    found += hit ? 1 : 0;
}
((float*)rho.data)[i] += d;
((wp::vec3*)gb.data)[i] += wp::vec3(sx, sy, sz);
((int*)count.data)[i] += found;
"""


@wp.func_native(_CUBIC_BOUNDARY_ROW)
def cubic_boundary_row(
    xbf: wp.array(dtype=float),
    psi: wp.array(dtype=float),
    j0: int,
    j1: int,
    i: int,
    xi: wp.vec3,
    H: float,
    rho: wp.array(dtype=float),
    gb: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
):
    """Boundary particles j0 <= k < j1 within the support of x_i: rho_i += sum psi_k W_ik,
    gb_i += sum psi_k grad W_ik, count_i += their number (Akinci 2012)."""
    ...


@wp.kernel
@flatten_groups
def cubic_boundary_sums(
    start: int,
    x: wp.array(dtype=wp.vec3),
    grid: GridInfo,
    xbf: wp.array(dtype=float),
    psi: wp.array(dtype=float),
    near: wp.array(dtype=wp.uint8),
    H: float,
    out: BoundarySums,
):
    # boundary._boundary_sums for the cubic spline, with a native (vectorised) row loop
    i = wp.tid() + start
    xi = x[i]
    c = cell_coord(xi, grid)
    out.gb[i] = wp.vec3(0.0)
    if near[cell_index(c, grid)] != wp.uint8(0):
        for row in range(9):
            slots = support_row_range(xi, c, row, grid, H)
            cubic_boundary_row(xbf, psi, slots[0], slots[1], i, xi, H, out.rho, out.gb, out.count)

/* camera.cl: the spec's primary rays for a packet of pixels. The host puts the eye at the
 * origin (camera-relative coordinates) and passes the orthonormal basis u, v, w and
 * h = tan(fov_y / 2). x, y: pixel coordinates per lane; (sx, sy): sub-pixel offset.
 *
 * Samples (docs/scene-format-notes.md "Sampling"): sample k of a pixel's `count` lies in
 * the stratified pattern of `count` (sample_offset): r = isqrt(count) rows, the first
 * count % r of them with count / r + 1 samples, the others count / r, evenly spaced
 * ((i + 0.5) / n_j, (j + 0.5) / r). A perfect square n*n is exactly the spec's n x n grid.
 *
 * Thin lens (camera.aperture > 0): the ray of sample k starts at a point of the lens disk
 * (radius P->lens_radius, in the u, v plane through the eye) and passes through the point
 * the pinhole ray would see on the plane in focus (distance P->focal_distance along w).
 * The lens point is stratum (k + hash(pixel)) mod count of the same pattern on the unit
 * square, jittered inside its stratum by an integer hash of (pixel, k), mapped to the disk
 * by Shirley and Chiu's concentric map: a pure function of (scene, pixel, sample), the
 * same integers as the reference renderer (reference/render.py: lens_samples). */

#define CAM_PI R(3.14159265358979323846)

inline v3 primary_direction(const __constant Params* P, vreal x, vreal y, real sx, real sy) {
    vreal px = (VR(2.0) * (x + VR(sx)) / VR(P->width) - VR(1.0)) * VR(P->h) * VR(P->aspect);
    vreal py = (VR(1.0) - VR(2.0) * (y + VR(sy)) / VR(P->height)) * VR(P->h);
    v3 d = v3_add(v3_splat(P->w), v3_add(v3_scale(v3_splat(P->u), px), v3_scale(v3_splat(P->v), py)));
    return v3_normalize(d);
}

/* Row j and column i of sample k in the stratified pattern of `count` samples, with the
 * row's sample count n_j and the row count r (scalar: the pixel samples). */
inline void pattern_cell(int k, int count, int* i, int* j, int* nj, int* r) {
    int rows = (int)sqrt((float)count);
    while (rows * rows > count) --rows;
    while ((rows + 1) * (rows + 1) <= count) ++rows;
    int base = count / rows, extra = count % rows, big = extra * (base + 1);
    *r = rows;
    if (k < big) {
        *j = k / (base + 1);
        *i = k % (base + 1);
        *nj = base + 1;
    } else {
        *j = extra + (k - big) / base;
        *i = (k - big) % base;
        *nj = base;
    }
}

#if TESSERA_THIN_LENS
typedef CAT(uint, TESSERA_PACKET) vuint;
#define CONVERT_VUINT CAT(convert_uint, TESSERA_PACKET)
#define AS_VUINT CAT(as_uint, TESSERA_PACKET)

/* Chris Wellons' lowbias32 integer hash (the reference renderer has the same). */
inline vuint lens_hash(vuint x) {
    x ^= x >> 16;
    x *= (vuint)0x7feb352du;
    x ^= x >> 15;
    x *= (vuint)0x846ca68bu;
    x ^= x >> 16;
    return x;
}

/* Lens point (lx, ly) in the unit disk for sample k of `count` at pixels (x, y). */
inline void lens_sample(vreal x, vreal y, int k, int count, vreal* lx, vreal* ly) {
    vuint hp = lens_hash(CONVERT_VUINT(x) ^ lens_hash(CONVERT_VUINT(y) ^ (vuint)0x9e3779b9u));
    vuint s = ((vuint)(uint)k + hp % (vuint)(uint)count) % (vuint)(uint)count;
    uint rows = (uint)sqrt((float)count);
    while (rows * rows > (uint)count) --rows;
    while ((rows + 1) * (rows + 1) <= (uint)count) ++rows;
    uint base = (uint)count / rows, extra = (uint)count % rows, big = extra * (base + 1);
    vuint lo = AS_VUINT(s < (vuint)big); /* per-lane select mask (-1 where true) */
    vuint s2 = s - (vuint)big;
    vuint j = select(extra + s2 / (vuint)base, s / (vuint)(base + 1), lo);
    vuint i = select(s2 % (vuint)base, s % (vuint)(base + 1), lo);
    vuint nj = select((vuint)base, (vuint)(base + 1), lo);
    vuint a = lens_hash(hp ^ ((vuint)(uint)k * (vuint)0x85ebca6bu + (vuint)1u));
    vuint b = lens_hash(a);
    vreal ja = CONVERT_VREAL(a >> 8) * VR(1.0 / 16777216.0);
    vreal jb = CONVERT_VREAL(b >> 8) * VR(1.0 / 16777216.0);
    vreal ux = (CONVERT_VREAL(i) + ja) / CONVERT_VREAL(nj);
    vreal uy = (CONVERT_VREAL(j) + jb) / VR((real)rows);
    /* concentric map of [0, 1)^2 to the unit disk */
    vreal ox = VR(2.0) * ux - VR(1.0), oy = VR(2.0) * uy - VR(1.0);
    vmask xbig = fabs(ox) > fabs(oy);
    vreal rad = select(oy, ox, xbig);
    vreal safe_x = select(ox, VR(1.0), ox == VR(0.0)), safe_y = select(oy, VR(1.0), oy == VR(0.0));
    vreal phi = select(VR(CAM_PI / 2.0) - VR(CAM_PI / 4.0) * (ox / safe_y), VR(CAM_PI / 4.0) * (oy / safe_x), xbig);
    vmask zero = (ox == VR(0.0)) & (oy == VR(0.0));
    *lx = select(rad * cos(phi), VR(0.0), zero);
    *ly = select(rad * sin(phi), VR(0.0), zero);
}
#endif

/* The primary ray of sample k of `count` through sub-pixel (sx, sy) of pixels (x, y):
 * the pinhole ray from the eye, or with a lens (P->lens_radius > 0) the thin-lens ray. */
inline void primary_ray(const __constant Params* P, vreal x, vreal y, real sx, real sy, int k, int count,
                        v3* o, v3* d) {
#if TESSERA_THIN_LENS
    if (P->lens_radius > 0.0f) {
        vreal px = (VR(2.0) * (x + VR(sx)) / VR(P->width) - VR(1.0)) * VR(P->h) * VR(P->aspect);
        vreal py = (VR(1.0) - VR(2.0) * (y + VR(sy)) / VR(P->height)) * VR(P->h);
        v3 dp = v3_add(v3_splat(P->w), v3_add(v3_scale(v3_splat(P->u), px), v3_scale(v3_splat(P->v), py)));
        v3 focus = v3_scale(dp, VR(P->focal_distance)); /* dp . w = 1 */
        vreal lx, ly;
        lens_sample(x, y, k, count, &lx, &ly);
        v3 lens = v3_add(v3_scale(v3_splat(P->u), lx * VR(P->lens_radius)),
                         v3_scale(v3_splat(P->v), ly * VR(P->lens_radius)));
        *o = lens;
        *d = v3_normalize(v3_sub(focus, lens));
        return;
    }
#endif
    *o = v3_make(VR(0.0), VR(0.0), VR(0.0));
    *d = primary_direction(P, x, y, sx, sy);
}

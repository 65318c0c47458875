/* camera.cl: the spec's primary ray. The host puts the eye at the origin (camera-relative
 * coordinates) and passes the orthonormal basis u, v, w and h = tan(fov_y / 2). */

inline real3 primary_direction(const __constant Params* P, uint x, uint y, real sx, real sy) {
    real px = (R(2.0) * ((real)x + sx) / (real)P->width - R(1.0)) * (real)P->h * (real)P->aspect;
    real py = (R(1.0) - R(2.0) * ((real)y + sy) / (real)P->height) * (real)P->h;
    return normalize(V3(P->w) + px * V3(P->u) + py * V3(P->v));
}

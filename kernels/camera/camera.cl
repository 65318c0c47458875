/* camera.cl: the spec's primary rays for a packet of pixels. The host puts the eye at the
 * origin (camera-relative coordinates) and passes the orthonormal basis u, v, w and
 * h = tan(fov_y / 2). x, y: pixel coordinates per lane; (sx, sy): sub-pixel offset. */

inline v3 primary_direction(const __constant Params* P, vreal x, vreal y, real sx, real sy) {
    vreal px = (VR(2.0) * (x + VR(sx)) / VR(P->width) - VR(1.0)) * VR(P->h) * VR(P->aspect);
    vreal py = (VR(1.0) - VR(2.0) * (y + VR(sy)) / VR(P->height)) * VR(P->h);
    v3 d = v3_add(v3_splat(P->w), v3_add(v3_scale(v3_splat(P->u), px), v3_scale(v3_splat(P->v), py)));
    return v3_normalize(d);
}

/* plane.cl: infinite two-sided plane n.x = dist, stored in world (camera-relative) space. */

inline vmask plane_intersect(float4 nd, v3 o, v3 d, vreal tmax, vreal* t_out) {
    v3 n = v3_splat(nd);
    vreal dn = v3_dot(n, d);
    vreal t = (VR(nd.w) - v3_dot(n, o)) / dn;
    *t_out = t;
    /* dn == 0: parallel, never hit (grazing along the plane). */
    return (dn != VR(0.0)) & (t > VR(0.0)) & (t < tmax);
}

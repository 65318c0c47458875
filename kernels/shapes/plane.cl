/* plane.cl: infinite two-sided plane n.x = dist, stored in world (camera-relative) space. */

inline vmask plane_intersect(float4 nd, v3 o, v3 d, vreal tmax, vreal* t_out) {
    v3 n = v3_splat(nd);
    vreal dn = v3_dot(n, d);
    vreal t = (VR(nd.w) - v3_dot(n, o)) / dn;
    *t_out = t;
    /* dn == 0: parallel, never hit (grazing along the plane). */
    return (dn != VR(0.0)) & (t > VR(0.0)) & (t < tmax);
}

/* (u, v) of a plane: its tangent frame; the host stores u, v as affine maps of the
 * normalized world point in m0, m1 (offsets reduced by the period). */
inline void plane_uv(const __global Object* ob, v3 p, v3 n, vreal* u_out, vreal* v_out) {
    *u_out = VR(ob->m0.x) * p.x + VR(ob->m0.y) * p.y + VR(ob->m0.z) * p.z + VR(ob->m0.w);
    *v_out = VR(ob->m1.x) * p.x + VR(ob->m1.y) * p.y + VR(ob->m1.z) * p.z + VR(ob->m1.w);
}

/* The entry points dispatch.cl calls for this shape (kernels/shapes/dispatch.cl: every
 * shape has shape_<name>_hit and shape_<name>_occluded with these parameters): */
inline vmask shape_plane_hit(const __global Object* ob, const __global BVHNode* nodes,
                     const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                     vreal* t, v3* n, bool* closed, vreal* u, vreal* v) {
    *closed = false;
    *n = v3_splat(ob->p0);
    return plane_intersect(ob->p0, o, d, tmax, t);
}

inline vmask shape_plane_occluded(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax) {
    vreal t;
    return plane_intersect(ob->p0, o, d, tmax, &t);
}

inline void shape_plane_uv(const __global Object* ob, v3 p, v3 n, vreal* u, vreal* v) { plane_uv(ob, p, n, u, v); }

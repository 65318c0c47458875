/* cone.cl: finite cone with its base disc of radius r at y0 and its apex at y1:
 * x^2 + z^2 = k^2 (y1 - y)^2 with k = r / (y1 - y0), y0 <= y <= y1; optional base cap.
 * For a packet; uses disc_hit from cylinder.cl. */

inline vmask cone_intersect(float4 p0, bool capped, v3 o_in, v3 d, vreal tmax, vreal* t_out, v3* n_out) {
    real r = p0.x, y0 = p0.y, y1 = p0.z;
    real k = r / (y1 - y0);
    real k2 = k * k;
    /* Solve from the ray's point of closest approach to the cone's centre: from far away
     * x^2 + z^2 and k^2 (y1 - y)^2 are large and nearly equal, and float32 would lose the
     * hit. t = tc + t' with t' the root for the rebased origin. */
    vreal tc = -(o_in.x * d.x + (o_in.y - VR(0.5 * (y0 + y1))) * d.y + o_in.z * d.z) / v3_dot(d, d);
    v3 o = v3_madd(o_in, d, tc);
    vreal h0 = VR(y1) - o.y; /* height below the apex at the rebased origin */
    vreal a = d.x * d.x + d.z * d.z - VR(k2) * d.y * d.y;
    vreal hb = o.x * d.x + o.z * d.z + VR(k2) * h0 * d.y;
    vreal c = o.x * o.x + o.z * o.z - VR(k2) * h0 * h0;
    vreal t0, t1;
    vmask quad = solve_quadratic(a, hb, c, hb * hb - a * c, &t0, &t1);
    /* A ray parallel to a generator (a ~ 0) meets the cone once: linear equation. */
    vmask lin = fabs(a) <= VR(1e-12) * (d.x * d.x + d.z * d.z + VR(k2) * d.y * d.y);
    vreal tl = -c / (VR(2.0) * hb);
    t0 = select(t0, tl, lin);
    t1 = select(t1, tl, lin);
    quad = select(quad, hb != VR(0.0), lin);
    /* The lower nappe only, between base and apex; nearer root first. */
    vreal ya = o.y + t0 * d.y, yb = o.y + t1 * d.y;
    vreal ta = tc + t0, tb = tc + t1;
    vmask oka = quad & (ta > VR(0.0)) & (ta < tmax) & (ya >= VR(y0)) & (ya <= VR(y1));
    vmask okb = quad & ~oka & (tb > VR(0.0)) & (tb < tmax) & (yb >= VR(y0)) & (yb <= VR(y1));
    vmask hit = oka | okb;
    vreal best = select(tmax, select(tb, ta, oka), hit);
    v3 p = v3_madd(o, d, select(t1, t0, oka)); /* the hit, from the rebased origin */
    /* Gradient of x^2 + z^2 - k^2 (y1 - y)^2; at the apex it vanishes: use the axis. */
    v3 n = v3_make(p.x, VR(k2) * (VR(y1) - p.y), p.z);
    vmask apex = (n.x == VR(0.0)) & (n.y == VR(0.0)) & (n.z == VR(0.0));
    n = v3_select(n, v3_make(VR(0.0), VR(1.0), VR(0.0)), apex);
    if (capped) disc_hit(y0, r, R(-1.0), o_in, d, &best, &n, &hit);
    *t_out = best;
    *n_out = n;
    return hit;
}

/* The entry points dispatch.cl calls for this shape (kernels/shapes/dispatch.cl: every
 * shape has shape_<name>_hit and shape_<name>_occluded with these parameters): */
inline vmask shape_cone_hit(const __global Object* ob, const __global BVHNode* nodes,
                     const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                     vreal* t, v3* n, bool* closed, vreal* u, vreal* v) {
    *closed = (ob->flags & OBJ_CAPPED) != 0u;
    return cone_intersect(ob->p0, *closed, o, d, tmax, t, n);
}

inline vmask shape_cone_occluded(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax) {
    vreal t;
    v3 n;
    return cone_intersect(ob->p0, (ob->flags & OBJ_CAPPED) != 0u, o, d, tmax, &t, &n);
}

inline void shape_cone_uv(const __global Object* ob, v3 p, v3 n, vreal* u, vreal* v) { revolved_uv(ob, p, n, u, v); }

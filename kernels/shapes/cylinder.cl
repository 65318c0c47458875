/* cylinder.cl: the seed lecture's finite cylinder x^2 + z^2 = r^2, y0 <= y <= y1, with
 * optional caps (discs at y0 and y1), for a packet. Object space: p0 = (r, y0, y1, -). */

/* A cap: the plane y = yc inside the disc of radius r (shared with the cone). Updates the
 * lanes whose cap hit is nearer than *best, with the cap normal (0, ny, 0). */
inline void disc_hit(real yc, real r, real ny, v3 o, v3 d, vreal* best, v3* n, vmask* any_hit) {
    vreal t = (VR(yc) - o.y) / d.y;
    vreal x = o.x + t * d.x, z = o.z + t * d.z;
    vmask ok = (d.y != VR(0.0)) & (t > VR(0.0)) & (t < *best) & (x * x + z * z <= VR(r * r));
    *best = select(*best, t, ok);
    *n = v3_select(*n, v3_make(VR(0.0), VR(ny), VR(0.0)), ok);
    *any_hit |= ok;
}

inline vmask cylinder_intersect(float4 p0, bool capped, v3 o, v3 d, vreal tmax, vreal* t_out, v3* n_out) {
    real r = p0.x, y0 = p0.y, y1 = p0.z;
    vreal best = tmax;
    v3 n = v3_make(VR(0.0), VR(0.0), VR(0.0));
    vmask hit = VM(0);
    /* Side: a t^2 + 2 hb t + c = 0 in the xz-plane, stable discriminant as for spheres. */
    vreal a = d.x * d.x + d.z * d.z;
    vreal hb = o.x * d.x + o.z * d.z;
    vreal lx = o.x - (hb / a) * d.x, lz = o.z - (hb / a) * d.z;
    vreal ll = sqrt(lx * lx + lz * lz);
    vreal disc = a * (VR(r) - ll) * (VR(r) + ll);
    vreal t0, t1;
    vmask ok = solve_quadratic(a, hb, o.x * o.x + o.z * o.z - VR(r * r), disc, &t0, &t1) & (a > VR(0.0));
    /* Keep a root only where the side exists (y0 <= y <= y1): nearer root first. */
    vreal ya = o.y + t0 * d.y, yb = o.y + t1 * d.y;
    vmask oka = ok & (t0 > VR(0.0)) & (t0 < best) & (ya >= VR(y0)) & (ya <= VR(y1));
    vmask okb = ok & ~oka & (t1 > VR(0.0)) & (t1 < best) & (yb >= VR(y0)) & (yb <= VR(y1));
    vreal ts = select(t1, t0, oka);
    vmask side = oka | okb;
    best = select(best, ts, side);
    n = v3_select(n, v3_make(o.x + ts * d.x, VR(0.0), o.z + ts * d.z), side);
    hit = side;
    if (capped) {
        disc_hit(y0, r, R(-1.0), o, d, &best, &n, &hit);
        disc_hit(y1, r, R(1.0), o, d, &best, &n, &hit);
    }
    *t_out = best;
    *n_out = n;
    return hit;
}

/* (u, v) of the cylinder and the cone (docs/textures.md): side by angle and height, caps
 * and base by planar projection; n says which. */
inline void revolved_uv(const __global Object* ob, v3 p, v3 n, vreal* u_out, vreal* v_out) {
    vreal u, v;
    real r = ob->p0.x, y0 = ob->p0.y, y1 = ob->p0.z;
    vmask cap = (n.x == VR(0.0)) & (n.z == VR(0.0)) & (fabs(n.y) == VR(1.0)) &
                ((p.y == VR(y0)) | (p.y == VR(y1)) | (n.y < VR(0.0)));
    vreal us = angle_u(p.x, p.z);
    vreal vs = clamp((p.y - VR(y0)) / VR(y1 - y0), VR(0.0), VR(1.0));
    vreal uc = clamp(VR(0.5) + p.x / VR(2.0 * r), VR(0.0), VR(1.0));
    vreal vc = clamp(select(VR(0.5) + p.z / VR(2.0 * r), VR(0.5) - p.z / VR(2.0 * r), n.y > VR(0.0)),
                     VR(0.0), VR(1.0));
    u = select(us, uc, cap);
    v = select(vs, vc, cap);
    *u_out = u;
    *v_out = v;
}

/* The entry points dispatch.cl calls for this shape (kernels/shapes/dispatch.cl: every
 * shape has shape_<name>_hit and shape_<name>_occluded with these parameters): */
inline vmask shape_cylinder_hit(const __global Object* ob, const __global BVHNode* nodes,
                     const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                     vreal* t, v3* n, bool* closed, vreal* u, vreal* v) {
    *closed = (ob->flags & OBJ_CAPPED) != 0u;
    return cylinder_intersect(ob->p0, *closed, o, d, tmax, t, n);
}

inline vmask shape_cylinder_occluded(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax) {
    vreal t;
    v3 n;
    return cylinder_intersect(ob->p0, (ob->flags & OBJ_CAPPED) != 0u, o, d, tmax, &t, &n);
}

inline void shape_cylinder_uv(const __global Object* ob, v3 p, v3 n, vreal* u, vreal* v) { revolved_uv(ob, p, n, u, v); }

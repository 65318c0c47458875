/* sphere.cl: ray-sphere intersection for a packet against one (uniform) sphere. */

/* Nearest root of |o + t d - c|^2 = r^2 in (0, tmax) per lane; d need not be unit length. */
inline vmask sphere_intersect(float4 cr, v3 o, v3 d, vreal tmax, vreal* t_out) {
    v3 f = v3_sub(o, v3_splat(cr));
    vreal r = VR(cr.w);
    vreal a = v3_dot(d, d);
    vreal hb = v3_dot(f, d);
    /* Discriminant as a (r - |l|)(r + |l|) with l = f - (f.d / a) d: no cancellation for
     * small spheres seen from far away (Ray Tracing Gems ch. 7). */
    v3 l = v3_madd(f, d, -(hb / a));
    vreal ll = sqrt(v3_dot(l, l));
    vreal disc = a * (r - ll) * (r + ll);
    vreal t0, t1;
    vmask ok = solve_quadratic(a, hb, v3_dot(f, f) - r * r, disc, &t0, &t1);
    /* Pick the nearest root inside (0, tmax). */
    vreal t = select(t1, t0, t0 > VR(0.0));
    *t_out = t;
    return ok & (t > VR(0.0)) & (t < tmax);
}

inline v3 sphere_normal(float4 cr, v3 p) { return v3_sub(p, v3_splat(cr)); }

/* (u, v) at object-space point p (docs/textures.md): longitude and latitude. */
inline void sphere_uv(const __global Object* ob, v3 p, v3 n, vreal* u_out, vreal* v_out) {
    vreal u, v;
    vreal r = VR(ob->p0.w);
    vreal qx = (p.x - VR(ob->p0.x)) / r, qy = (p.y - VR(ob->p0.y)) / r, qz = (p.z - VR(ob->p0.z)) / r;
    u = angle_u(qx, qz);
    v = asin(clamp(qy, VR(-1.0), VR(1.0))) / VR(TEX_PI) + VR(0.5);
    *u_out = u;
    *v_out = v;
}

/* The entry points dispatch.cl calls for this shape (kernels/shapes/dispatch.cl: every
 * shape has shape_<name>_hit and shape_<name>_occluded with these parameters): */
inline vmask shape_sphere_hit(const __global Object* ob, const __global BVHNode* nodes,
                     const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax,
                     vreal* t, v3* n, bool* closed, vreal* u, vreal* v) {
    return sphere_intersect(ob->p0, o, d, tmax, t); /* n: shape_sphere_hit_normal, once accepted */
}

inline vmask shape_sphere_occluded(const __global Object* ob, const __global BVHNode* nodes,
                          const __global float4* geom, v3 o, v3 d, vmask active, vreal tmax) {
    vreal t;
    return sphere_intersect(ob->p0, o, d, tmax, &t);
}

/* The object-space normal of an accepted hit at p (computed once the hit is the nearest). */
inline v3 shape_sphere_hit_normal(const __global Object* ob, v3 p) { return sphere_normal(ob->p0, p); }

inline void shape_sphere_uv(const __global Object* ob, v3 p, v3 n, vreal* u, vreal* v) { sphere_uv(ob, p, n, u, v); }

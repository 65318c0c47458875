/* _funcs.cl: small numeric helpers shared by the shapes and the integrator. */

/* Map a world-space (camera-relative) point/vector into an object's space. */
inline real3 xform_point(const __global Object* o, real3 p) {
    return (real3)(dot(V3(o->m0), p) + (real)o->m0.w, dot(V3(o->m1), p) + (real)o->m1.w,
                   dot(V3(o->m2), p) + (real)o->m2.w);
}
inline real3 xform_vector(const __global Object* o, real3 d) {
    return (real3)(dot(V3(o->m0), d), dot(V3(o->m1), d), dot(V3(o->m2), d));
}
/* Normals transform with the inverse transpose: n_w = transpose(M^-1) n_obj. */
inline real3 xform_normal(const __global Object* o, real3 n) {
    return V3(o->m0) * n.x + V3(o->m1) * n.y + V3(o->m2) * n.z;
}

/* Offset a spawned ray's origin off the surface along n (the side the new ray leaves to),
 * by a constant number of ULPs (Ray Tracing Gems ch. 6, Waechter & Binder); near the
 * origin, where ULPs vanish, by a small absolute amount. The host normalizes the scene to
 * unit scale around the camera, so the constants are scale-free. */
inline real3 offset_ray(real3 p, real3 n) {
    const real origin = R(1.0 / 32.0);
    const real float_scale = R(1.0 / 65536.0);
    const real int_scale = R(256.0);
    ireal3 of_i = convert_ireal3(int_scale * n);
    ireal3 bits = as_ireal3(p);
    ireal3 moved = bits + select(of_i, -of_i, isless(p, (real3)(R(0.0))));
    real3 p_i = as_real3(moved);
    real3 p_f = p + float_scale * n;
    return select(p_i, p_f, isless(fabs(p), (real3)(origin)));
}

/* Roots of a t^2 + 2 hb t + c = 0 given the discriminant disc = hb^2 - a c >= 0, without
 * cancellation: q = -(hb + sign(hb) sqrt(disc)); the roots are c/q and q/a (ordered). */
inline int solve_quadratic(real a, real hb, real c, real disc, real* t0, real* t1) {
    if (disc < R(0.0)) return 0;
    real s = sqrt(disc);
    real q = -(hb + copysign(s, hb));
    real r0, r1;
    if (q == R(0.0)) { /* hb == 0 and disc == 0: double root at 0 (or c == 0) */
        r0 = r1 = R(0.0);
    } else {
        r0 = c / q;
        r1 = q / a;
    }
    *t0 = fmin(r0, r1);
    *t1 = fmax(r0, r1);
    return 1;
}

inline real max3(real3 v) { return fmax(v.x, fmax(v.y, v.z)); }

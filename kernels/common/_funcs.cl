/* _funcs.cl: per-lane 3-vector arithmetic, ray-origin offsetting and the stable quadratic,
 * shared by the shapes and the integrator. */

inline v3 v3_make(vreal x, vreal y, vreal z) { v3 r = {x, y, z}; return r; }
inline v3 v3_splat(float4 s) { return v3_make(VR(s.x), VR(s.y), VR(s.z)); }
inline v3 v3_add(v3 a, v3 b) { return v3_make(a.x + b.x, a.y + b.y, a.z + b.z); }
inline v3 v3_sub(v3 a, v3 b) { return v3_make(a.x - b.x, a.y - b.y, a.z - b.z); }
inline v3 v3_mul(v3 a, v3 b) { return v3_make(a.x * b.x, a.y * b.y, a.z * b.z); }
inline v3 v3_scale(v3 a, vreal s) { return v3_make(a.x * s, a.y * s, a.z * s); }
inline v3 v3_neg(v3 a) { return v3_make(-a.x, -a.y, -a.z); }
inline vreal v3_dot(v3 a, v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline v3 v3_madd(v3 a, v3 b, vreal s) { return v3_make(a.x + b.x * s, a.y + b.y * s, a.z + b.z * s); }
inline v3 v3_normalize(v3 a) {
    vreal inv = VR(1.0) / sqrt(v3_dot(a, a));
    return v3_scale(a, inv);
}
/* Lanes where m is set take b, the others keep a. */
inline v3 v3_select(v3 a, v3 b, vmask m) {
    return v3_make(select(a.x, b.x, m), select(a.y, b.y, m), select(a.z, b.z, m));
}
inline vreal v3_max(v3 a) { return fmax(a.x, fmax(a.y, a.z)); }

/* Uniform affine maps of an object (rows m0..m2: world -> object). */
inline v3 xform_point(const __global Object* o, v3 p) {
    return v3_make(VR(o->m0.x) * p.x + VR(o->m0.y) * p.y + VR(o->m0.z) * p.z + VR(o->m0.w),
                   VR(o->m1.x) * p.x + VR(o->m1.y) * p.y + VR(o->m1.z) * p.z + VR(o->m1.w),
                   VR(o->m2.x) * p.x + VR(o->m2.y) * p.y + VR(o->m2.z) * p.z + VR(o->m2.w));
}
inline v3 xform_vector(const __global Object* o, v3 d) {
    return v3_make(VR(o->m0.x) * d.x + VR(o->m0.y) * d.y + VR(o->m0.z) * d.z,
                   VR(o->m1.x) * d.x + VR(o->m1.y) * d.y + VR(o->m1.z) * d.z,
                   VR(o->m2.x) * d.x + VR(o->m2.y) * d.y + VR(o->m2.z) * d.z);
}
/* Normals transform with the inverse transpose: n_w = transpose(M^-1) n_obj. */
inline v3 xform_normal(const __global Object* o, v3 n) {
    return v3_make(VR(o->m0.x) * n.x + VR(o->m1.x) * n.y + VR(o->m2.x) * n.z,
                   VR(o->m0.y) * n.x + VR(o->m1.y) * n.y + VR(o->m2.y) * n.z,
                   VR(o->m0.z) * n.x + VR(o->m1.z) * n.y + VR(o->m2.z) * n.z);
}

/* Offset a spawned ray's origin off the surface along n (the side the new ray leaves to),
 * by a constant number of ULPs (Ray Tracing Gems ch. 6, Waechter & Binder); near the
 * origin, where ULPs vanish, by a small absolute amount. The host normalizes the scene to
 * unit scale around the camera, so the constants are scale-free. */
inline vreal offset_component(vreal p, vreal n) {
    const real origin = R(1.0 / 32.0);
    const real float_scale = R(1.0 / 65536.0);
    const real int_scale = R(256.0);
    vmask of_i = CONVERT_VMASK(int_scale * n);
    vmask bits = AS_VMASK(p);
    vreal p_i = AS_VREAL(bits + select(of_i, -of_i, p < VR(0.0)));
    return select(p_i, p + float_scale * n, fabs(p) < VR(origin));
}
inline v3 offset_ray(v3 p, v3 n) {
    return v3_make(offset_component(p.x, n.x), offset_component(p.y, n.y),
                   offset_component(p.z, n.z));
}

/* Roots of a t^2 + 2 hb t + c = 0 per lane given disc = hb^2 - a c, without cancellation:
 * q = -(hb + sign(hb) sqrt(disc)); the roots are c/q and q/a, returned ordered. Lanes with
 * disc < 0 return false in the mask. */
inline vmask solve_quadratic(vreal a, vreal hb, vreal c, vreal disc, vreal* t0, vreal* t1) {
    vmask ok = disc >= VR(0.0);
    vreal s = sqrt(fmax(disc, VR(0.0)));
    vreal q = -(hb + copysign(s, hb));
    vmask qz = q == VR(0.0);
    vreal r0 = select(c / q, VR(0.0), qz);
    vreal r1 = select(q / a, VR(0.0), qz);
    *t0 = fmin(r0, r1);
    *t1 = fmax(r0, r1);
    return ok;
}

/* Texture coordinates (the shapes' <shape>_uv): u from the angle around the y axis,
 * shared by sphere, cylinder and cone sides. */
#define TEX_PI R(3.14159265358979323846)

inline vreal angle_u(vreal x, vreal z) {
    vreal theta = atan2(z, x);
    return select(VR(1.0) - theta / VR(2.0 * TEX_PI), -theta / VR(2.0 * TEX_PI), theta < VR(0.0));
}

/* sphere.cl: ray-sphere intersection (closest hit and any hit), stable quadratic. */

/* Nearest root of |o + t d - c|^2 = r^2 in (tmin, tmax); d need not be unit length. */
inline bool sphere_intersect(real3 c, real r, real3 o, real3 d, real tmin, real tmax, real* t_out) {
    real3 f = o - c;
    real a = dot(d, d);
    real hb = dot(f, d);
    /* Discriminant as a (r - |l|)(r + |l|) with l = f - (f.d / a) d: no cancellation
     * for small spheres seen from far away (Ray Tracing Gems ch. 7). */
    real3 l = f - (hb / a) * d;
    real ll = length(l);
    real disc = a * (r - ll) * (r + ll);
    real t0, t1;
    if (!solve_quadratic(a, hb, dot(f, f) - r * r, disc, &t0, &t1)) return false;
    /* Pick the nearest root inside (tmin, tmax). */
    real t = (t0 > tmin) ? t0 : t1;
    if (t <= tmin || t >= tmax) return false;
    *t_out = t;
    return true;
}

inline real3 sphere_normal(real3 c, real3 p) { return p - c; }

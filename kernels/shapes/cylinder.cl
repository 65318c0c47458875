/* cylinder.cl: the seed lecture's finite cylinder x^2 + z^2 = r^2, y0 <= y <= y1, with
 * optional caps (discs at y0 and y1). part: 0 side, 1 cap at y0, 2 cap at y1. */

/* Caps: the planes y = y0 and y = y1 inside the disc of radius r (shared with the cone). */
inline void disc_hit(real yc, real r, real3 o, real3 d, real tmin, real* best, uint* part,
                     uint which) {
    if (d.y == R(0.0)) return;
    real t = (yc - o.y) / d.y;
    if (t <= tmin || t >= *best) return;
    real x = o.x + t * d.x, z = o.z + t * d.z;
    if (x * x + z * z <= r * r) {
        *best = t;
        *part = which;
    }
}

inline bool cylinder_intersect(real r, real y0, real y1, bool capped, real3 o, real3 d, real tmin,
                               real tmax, real* t_out, uint* part) {
    real best = tmax;
    uint p = 0u;
    /* Side: a t^2 + 2 hb t + c = 0 in the xz-plane, stable discriminant as for spheres. */
    real a = d.x * d.x + d.z * d.z;
    if (a > R(0.0)) {
        real hb = o.x * d.x + o.z * d.z;
        real lx = o.x - (hb / a) * d.x, lz = o.z - (hb / a) * d.z;
        real ll = sqrt(lx * lx + lz * lz);
        real disc = a * (r - ll) * (r + ll);
        real t0, t1;
        if (solve_quadratic(a, hb, o.x * o.x + o.z * o.z - r * r, disc, &t0, &t1)) {
            /* Keep a root only where the side exists (y0 <= y <= y1). */
            real ya = o.y + t0 * d.y;
            if (t0 > tmin && t0 < best && ya >= y0 && ya <= y1) {
                best = t0;
                p = 0u;
            } else {
                real yb = o.y + t1 * d.y;
                if (t1 > tmin && t1 < best && yb >= y0 && yb <= y1) {
                    best = t1;
                    p = 0u;
                }
            }
        }
    }
    if (capped) {
        disc_hit(y0, r, o, d, tmin, &best, &p, 1u);
        disc_hit(y1, r, o, d, tmin, &best, &p, 2u);
    }
    if (best >= tmax) return false;
    *t_out = best;
    *part = p;
    return true;
}

inline real3 cylinder_normal(real3 p, uint part) {
    if (part == 1u) return (real3)(R(0.0), R(-1.0), R(0.0));
    if (part == 2u) return (real3)(R(0.0), R(1.0), R(0.0));
    return (real3)(p.x, R(0.0), p.z);
}

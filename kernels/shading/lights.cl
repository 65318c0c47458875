/* lights.cl: direction, distance and unshadowed intensity of each light kind at a point. */

/* Returns the light's intensity at p (color * f_att * spot factor); L: unit vector to the
 * light; dist: distance to it (REAL_MAX for directional lights). */
inline real3 light_sample(const __global Light* lt, real3 p, real3* L, real* dist) {
    real3 color = V3(lt->color);
#if TESSERA_HAS_DIRECTIONAL
    if (lt->type == LIGHT_DIRECTIONAL) {
        *L = V3(lt->pos);
        *dist = REAL_MAX;
        return color;
    }
#endif
    real3 to = V3(lt->pos) - p;
    real d = length(to);
    *L = to / d;
    *dist = d;
    /* f_att = min(1, 1 / (c1 + c2 d + c3 d^2)); a zero denominator means no attenuation. */
    real den = (real)lt->atten.x + (real)lt->atten.y * d + (real)lt->atten.z * d * d;
    real f = den > R(0.0) ? fmin(R(1.0), R(1.0) / den) : R(1.0);
#if TESSERA_HAS_SPOT
    if (lt->type == LIGHT_SPOT) {
        /* x: angle between the spot axis and the ray from the light to the point. */
        real x = acos(clamp(-dot(V3(lt->spot), *L), R(-1.0), R(1.0)));
        real outer = (real)lt->spot.w, inner = (real)lt->spot2.x, pen = (real)lt->spot2.y;
        if (x > outer) return (real3)(R(0.0));
        if (x > inner) {
            real u = (x - inner) / pen;
            f *= R(1.0) - (R(3.0) * u * u - R(2.0) * u * u * u);
        }
    }
#endif
    return color * f;
}

/* bvh.cl: BVH node decoding and the packet-box slab test, shared by the top-level walk
 * over objects (dispatch.cl) and the per-mesh walk over triangles (mesh.cl).
 *
 * Node layout (scene/bvh.py): bmin.w holds, as uint bits, the first child (inner node;
 * the two children sit side by side, the first on the lower side of the split axis) or the
 * first primitive (leaf); bmax.w holds the primitive count in its low 30 bits (0: inner
 * node) and the split axis in bits 30-31. */

#define BVH_STACK 64
#define NODE_FIRST(nd) as_uint((nd)->bmin.w)
#define NODE_COUNT(nd) (as_uint((nd)->bmax.w) & 0x3fffffffu)
#define NODE_AXIS(nd) (as_uint((nd)->bmax.w) >> 30)

/* Slab test of a node box against the active lanes, within (0, tmax). */
inline vmask node_hit(const __global BVHNode* nd, v3 ro, v3 inv, vreal tmax, vmask active) {
    vreal ax = (VR(nd->bmin.x) - ro.x) * inv.x, bx = (VR(nd->bmax.x) - ro.x) * inv.x;
    vreal ay = (VR(nd->bmin.y) - ro.y) * inv.y, by = (VR(nd->bmax.y) - ro.y) * inv.y;
    vreal az = (VR(nd->bmin.z) - ro.z) * inv.z, bz = (VR(nd->bmax.z) - ro.z) * inv.z;
    vreal t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmax(fmin(az, bz), VR(0.0)));
    vreal t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmin(fmax(az, bz), tmax));
    return active & (t0 <= t1);
}

/* Bit a of the result is set when the packet travels towards -a (the sign of the sum of
 * the active lanes' direction components): near-first traversal visits the upper child
 * first along such an axis. One choice per packet keeps control flow uniform. */
inline uint packet_dir_signs(v3 d, vmask active) {
    real sx[TESSERA_PACKET], sy[TESSERA_PACKET], sz[TESSERA_PACKET];
    VSTORE(select(VR(0.0), d.x, active), 0, sx);
    VSTORE(select(VR(0.0), d.y, active), 0, sy);
    VSTORE(select(VR(0.0), d.z, active), 0, sz);
    real x = R(0.0), y = R(0.0), z = R(0.0);
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        x += sx[l];
        y += sy[l];
        z += sz[l];
    }
    return (x < R(0.0) ? 1u : 0u) | (y < R(0.0) ? 2u : 0u) | (z < R(0.0) ? 4u : 0u);
}

inline v3 safe_inverse(v3 d) { return v3_make(VR(1.0) / d.x, VR(1.0) / d.y, VR(1.0) / d.z); }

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

/* Horizontal min / max over the lanes of a packet value. */
#if TESSERA_PACKET == 16
#define _HALF8(v, op) op((v).lo, (v).hi)
#else
#define _HALF8(v, op) (v)
#endif
inline real vhmin(vreal v) {
    CAT(REAL_NAME, 8) a = _HALF8(v, fmin);
    real4 b = fmin(a.lo, a.hi);
    real2 c = fmin(b.lo, b.hi);
    return fmin(c.x, c.y);
}
inline real vhmax(vreal v) {
    CAT(REAL_NAME, 8) a = _HALF8(v, fmax);
    real4 b = fmax(a.lo, a.hi);
    real2 c = fmax(b.lo, b.hi);
    return fmax(c.x, c.y);
}

#if TESSERA_BVH_WIDTH > 2
/* Wide nodes (scene/bvh.py: collapse): node i is 8 rows of W words at word 8 W i: the W
 * children's xmin, xmax, ymin, ymax, zmin, zmax, then the child (inner: wide node index;
 * leaf: first primitive; WIDE_EMPTY: no child, occupied slots come first) and the leaf's
 * primitive count (0: inner child). A stack entry is a child with each lane's entry
 * distance into its box (REAL_MAX for lanes that miss it), so a popped entry is skipped
 * exactly when the binary walk's re-test of its box would fail on every lane; every wide
 * level pushes at most W - 1 entries above the one it pops. */
#define WIDE_W TESSERA_BVH_WIDTH
#define WIDE_EMPTY 0xffffffffu
#if WIDE_W == 4
#define WIDE_STEPS 2
#elif WIDE_W == 8
#define WIDE_STEPS 3
#else
#error "TESSERA_BVH_WIDTH must be 2, 4 or 8"
#endif
#define WIDE_STACK ((WIDE_W - 1) * ((BVH_STACK + WIDE_STEPS - 1) / WIDE_STEPS) + 1)

typedef struct {
    uint node[WIDE_STACK];
    uint count[WIDE_STACK];
    real key[WIDE_STACK];    /* nearest entry over the lanes: the visiting order */
    vreal entry[WIDE_STACK]; /* per lane */
    int sp;
} WideStack;

inline void wide_start(WideStack* s, uint root) {
    s->node[0] = root;
    s->count[0] = 0u;
    s->key[0] = R(0.0);
    s->entry[0] = VR(0.0);
    s->sp = 1;
}

/* Push the children of wide node `node` that some active lane enters within (0, tmax),
 * sorted so the one with the nearest entry (over the lanes that enter it) pops first:
 * hits found there shrink tmax and cull the rest. A child no lane enters is skipped
 * (packet culling). */
inline void wide_push(WideStack* s, const __global BVHNode* nodes, uint node, v3 ro, v3 inv,
                      vreal tmax, vmask active) {
    const __global float* wn = (const __global float*)nodes + (size_t)node * (8u * WIDE_W);
    const __global uint* wu = (const __global uint*)wn;
    int base = s->sp;
    for (int c = 0; c < WIDE_W; ++c) {
        uint ch = wu[6 * WIDE_W + c];
        if (ch == WIDE_EMPTY) break;
        vreal ax = (VR(wn[c]) - ro.x) * inv.x, bx = (VR(wn[WIDE_W + c]) - ro.x) * inv.x;
        vreal ay = (VR(wn[2 * WIDE_W + c]) - ro.y) * inv.y, by = (VR(wn[3 * WIDE_W + c]) - ro.y) * inv.y;
        vreal az = (VR(wn[4 * WIDE_W + c]) - ro.z) * inv.z, bz = (VR(wn[5 * WIDE_W + c]) - ro.z) * inv.z;
        vreal t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmax(fmin(az, bz), VR(0.0)));
        vreal t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmin(fmax(az, bz), tmax));
        vmask h = active & (t0 <= t1);
        if (!any(h)) continue;
        vreal ent = select(VR(REAL_MAX), t0, h);
        real e = vhmin(ent);
        /* insertion into [base, sp): entries in decreasing key */
        int j = s->sp++;
        while (j > base && s->key[j - 1] < e) {
            s->node[j] = s->node[j - 1];
            s->count[j] = s->count[j - 1];
            s->key[j] = s->key[j - 1];
            s->entry[j] = s->entry[j - 1];
            --j;
        }
        s->node[j] = ch;
        s->count[j] = wu[7 * WIDE_W + c];
        s->key[j] = e;
        s->entry[j] = ent;
    }
}

/* Pop the next entry some active lane still enters before its tmax: false when the stack
 * is empty. */
inline bool wide_pop(WideStack* s, vreal tmax, vmask active, uint* node, uint* count) {
    while (s->sp > 0) {
        int i = --s->sp;
        if (!any(active & (s->entry[i] <= tmax))) continue;
        *node = s->node[i];
        *count = s->count[i];
        return true;
    }
    return false;
}
#endif

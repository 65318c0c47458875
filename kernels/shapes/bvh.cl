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

/* Whether every active lane starts at the same point (a pinhole camera's primary rays),
 * and that point: the slab test then takes the box's differences in scalar. */
inline bool uniform_origin(v3 o, vmask active, real* os) {
    mask_t act[TESSERA_PACKET];
    real x[TESSERA_PACKET], y[TESSERA_PACKET], z[TESSERA_PACKET];
    VSTORE(active, 0, act);
    VSTORE(o.x, 0, x);
    VSTORE(o.y, 0, y);
    VSTORE(o.z, 0, z);
    bool first = true, same = true;
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        if (!act[l]) continue;
        if (first) {
            os[0] = x[l];
            os[1] = y[l];
            os[2] = z[l];
            first = false;
        }
        same &= x[l] == os[0] && y[l] == os[1] && z[l] == os[2];
    }
    return same && !first;
}

/* node_hit, with the box's differences from a packet-uniform origin os in scalar when uo
 * (the same values). */
inline vmask node_hit_from(const __global BVHNode* nd, bool uo, const real* os, v3 ro, v3 inv,
                           vreal tmax, vmask active) {
    if (!uo) return node_hit(nd, ro, inv, tmax, active);
    vreal ax = VR(nd->bmin.x - os[0]) * inv.x, bx = VR(nd->bmax.x - os[0]) * inv.x;
    vreal ay = VR(nd->bmin.y - os[1]) * inv.y, by = VR(nd->bmax.y - os[1]) * inv.y;
    vreal az = VR(nd->bmin.z - os[2]) * inv.z, bz = VR(nd->bmax.z - os[2]) * inv.z;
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
typedef CAT(REAL_NAME, WIDE_W) wreal; /* one value per child */
typedef CAT(MASK_NAME, WIDE_W) wmask;
#define WLOAD(row, wn) CAT(CAT(convert_, REAL_NAME), WIDE_W)(CAT(vload, WIDE_W)(row, wn))

typedef struct {
    uint node[WIDE_STACK];
    uint count[WIDE_STACK];
    real key[WIDE_STACK];    /* nearest entry over the lanes: the visiting order */
    vreal entry[WIDE_STACK]; /* per lane */
    int sp;
    /* Packet culling: when every active lane has the same origin os and a finite inverse
     * direction, inv lies per axis in [ilo, ihi]; interval arithmetic over the W child boxes
     * at once then skips the children no lane can enter before the per-lane test. */
    bool frustum;
    real os[3], ilo[3], ihi[3];
} WideStack;

inline void wide_start(WideStack* s, uint root, v3 ro, v3 inv, vmask active) {
    s->node[0] = root;
    s->count[0] = 0u;
    s->key[0] = R(0.0);
    s->entry[0] = VR(0.0);
    s->sp = 1;
    mask_t act[TESSERA_PACKET];
    real o[3][TESSERA_PACKET], iv[3][TESSERA_PACKET];
    VSTORE(active, 0, act);
    VSTORE(ro.x, 0, o[0]);
    VSTORE(ro.y, 0, o[1]);
    VSTORE(ro.z, 0, o[2]);
    VSTORE(inv.x, 0, iv[0]);
    VSTORE(inv.y, 0, iv[1]);
    VSTORE(inv.z, 0, iv[2]);
    bool any_lane = false, ok = true;
    for (int l = 0; l < TESSERA_PACKET; ++l) {
        if (!act[l]) continue;
        for (int a = 0; a < 3; ++a) {
            if (!any_lane) {
                s->os[a] = o[a][l];
                s->ilo[a] = s->ihi[a] = iv[a][l];
            }
            ok &= o[a][l] == s->os[a] && isfinite(iv[a][l]);
            s->ilo[a] = fmin(s->ilo[a], iv[a][l]);
            s->ihi[a] = fmax(s->ihi[a], iv[a][l]);
        }
        any_lane = true;
    }
    s->frustum = ok && any_lane;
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
    mask_t maybe[WIDE_W];
    if (s->frustum) {
        real reach = vhmax(select(VR(-REAL_MAX), tmax, active));
        wreal lo = (wreal)(R(0.0)), hi = (wreal)(reach);
        for (int a = 0; a < 3; ++a) {
            wreal n0 = WLOAD(2 * a, wn) - s->os[a], n1 = WLOAD(2 * a + 1, wn) - s->os[a];
            wreal p0 = n0 * s->ilo[a], p1 = n0 * s->ihi[a], p2 = n1 * s->ilo[a], p3 = n1 * s->ihi[a];
            lo = fmax(lo, fmin(fmin(p0, p1), fmin(p2, p3)));
            hi = fmin(hi, fmax(fmax(p0, p1), fmax(p2, p3)));
        }
        CAT(vstore, WIDE_W)(lo <= hi, 0, maybe);
    }
    for (int c = 0; c < WIDE_W; ++c) {
        uint ch = wu[6 * WIDE_W + c];
        if (ch == WIDE_EMPTY) break;
        vreal ax, bx, ay, by, az, bz;
        if (s->frustum) {
            if (!maybe[c]) continue;
            ax = VR(wn[c] - s->os[0]) * inv.x, bx = VR(wn[WIDE_W + c] - s->os[0]) * inv.x;
            ay = VR(wn[2 * WIDE_W + c] - s->os[1]) * inv.y, by = VR(wn[3 * WIDE_W + c] - s->os[1]) * inv.y;
            az = VR(wn[4 * WIDE_W + c] - s->os[2]) * inv.z, bz = VR(wn[5 * WIDE_W + c] - s->os[2]) * inv.z;
        } else {
            ax = (VR(wn[c]) - ro.x) * inv.x, bx = (VR(wn[WIDE_W + c]) - ro.x) * inv.x;
            ay = (VR(wn[2 * WIDE_W + c]) - ro.y) * inv.y, by = (VR(wn[3 * WIDE_W + c]) - ro.y) * inv.y;
            az = (VR(wn[4 * WIDE_W + c]) - ro.z) * inv.z, bz = (VR(wn[5 * WIDE_W + c]) - ro.z) * inv.z;
        }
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

#if TESSERA_BVH_WIDTH > 2
/* Per-ray mode: one ray meets the W child boxes of a node in one W-wide vector operation
 * (the GPU's natural mode, and the CPU's for packets whose active lanes have thinned out:
 * see TESSERA_RAY_LANES in mesh.cl). */

typedef struct {
    real o[3], inv[3];
} WideRay;

/* Entry distance of the ray into each child of wide node `node` within (0, tmax); REAL_MAX
 * where it misses or the slot is empty. */
inline wreal wide_ray_entry(const __global BVHNode* nodes, uint node, const WideRay* r, real tmax) {
    const __global float* wn = (const __global float*)nodes + (size_t)node * (8u * WIDE_W);
    wreal ax = (WLOAD(0, wn) - r->o[0]) * r->inv[0], bx = (WLOAD(1, wn) - r->o[0]) * r->inv[0];
    wreal ay = (WLOAD(2, wn) - r->o[1]) * r->inv[1], by = (WLOAD(3, wn) - r->o[1]) * r->inv[1];
    wreal az = (WLOAD(4, wn) - r->o[2]) * r->inv[2], bz = (WLOAD(5, wn) - r->o[2]) * r->inv[2];
    wreal t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmax(fmin(az, bz), (wreal)(R(0.0))));
    wreal t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmin(fmax(az, bz), (wreal)(tmax)));
    CAT(uint, WIDE_W) ch = CAT(vload, WIDE_W)(6, (const __global uint*)wn);
    wmask ok = (t0 <= t1) & CAT(CAT(convert_, MASK_NAME), WIDE_W)(ch != (CAT(uint, WIDE_W))(WIDE_EMPTY));
    return select((wreal)(REAL_MAX), t0, ok);
}

typedef struct {
    uint node[WIDE_STACK];
    uint count[WIDE_STACK];
    real entry[WIDE_STACK];
    int sp;
} RayStack;

/* Push the children the ray enters, nearest on top. */
inline void ray_push(RayStack* s, const __global BVHNode* nodes, uint node, const WideRay* r,
                     real tmax) {
    real ent[WIDE_W];
    CAT(vstore, WIDE_W)(wide_ray_entry(nodes, node, r, tmax), 0, ent);
    const __global uint* wu = (const __global uint*)nodes + (size_t)node * (8u * WIDE_W);
    int base = s->sp;
    for (int c = 0; c < WIDE_W; ++c) {
        real e = ent[c];
        if (e == REAL_MAX) continue;
        int j = s->sp++;
        while (j > base && s->entry[j - 1] < e) {
            s->node[j] = s->node[j - 1];
            s->count[j] = s->count[j - 1];
            s->entry[j] = s->entry[j - 1];
            --j;
        }
        s->node[j] = wu[6 * WIDE_W + c];
        s->count[j] = wu[7 * WIDE_W + c];
        s->entry[j] = e;
    }
}

inline bool ray_pop(RayStack* s, real tmax, uint* node, uint* count) {
    while (s->sp > 0) {
        int i = --s->sp;
        if (s->entry[i] > tmax) continue;
        *node = s->node[i];
        *count = s->count[i];
        return true;
    }
    return false;
}
#endif

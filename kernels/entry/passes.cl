/* passes.cl: render passes besides colour (image.passes; compiled in with TESSERA_PASSES=1
 * only, so a colour-only variant is the same code as without this file).
 *
 * Per sample, the integrator hands the primary ray's first hit (shade_packet at depth 0,
 * render.cl) to passes_hit, which accumulates it; per pixel, PASS_FLOATS floats go to their
 * own output buffer (the colour packet layout of render.cl is untouched):
 *   0 alpha      fraction of the samples whose primary ray hit something
 *   1 depth      first sample: distance along the primary ray (scene scale; REAL_MAX: miss)
 *   2..4 normal  mean over samples of the unit shading normal facing the ray (miss: 0)
 *   5..7 albedo  mean over samples of kd O_d' (the diffuse reflectance, textured) (miss: 0)
 *   8..10 p      first sample: hit point, camera-relative at scene scale (miss: 0)
 *   11 object    first sample: the object's tie priority (dispatch.cl object_prio; -1: miss)
 *   12 material  first sample: material index (-1: miss)
 * The host turns depth and p into world units and the object slot into the object's index. */
#ifndef TESSERA_PASSES
#error "TESSERA_PASSES must be defined by the host to 0 or 1"
#endif
#if TESSERA_PASSES
#define PASS_FLOATS 13
/* render.cl's hooks: the accumulator parameter of render_packet and the kernel's buffer. */
#define PASS_PARAM , PassAcc* pa
#define PASS_ARG , &pa
#define PASS_OUT_PARAM , __global float* pass_out
/* ... and of trace and shade_packet: the accumulator and the sample's index */
#define PASS_HIT_PARAM , PassAcc *pa, int pk
#define PASS_HIT_ARG , pa, pk

typedef struct {
    vreal alpha;
    v3 n, albedo;
    vreal depth;
    v3 p;
    vmask obj, mat;
} PassAcc;

inline void passes_init(PassAcc* a) {
    v3 zero = v3_make(VR(0.0), VR(0.0), VR(0.0));
    a->alpha = VR(0.0);
    a->n = zero;
    a->albedo = zero;
    a->depth = VR(REAL_MAX);
    a->p = zero;
    a->obj = VM(-1);
    a->mat = VM(-1);
}

/* Add sample k's first hit (k == 0: the first sample, which gives depth, position and
 * ids): the hit, the lanes that hit and the shading normal facing the ray, as the
 * integrator found them. */
inline void passes_hit(const __global Material* materials, const __global float4* texels,
                       const __global TextureInfo* texinfo, const Hit* hit_in, vmask hitm, v3 o,
                       v3 d, v3 N, int k, PassAcc* a) {
    Hit hit = *hit_in;
    v3 zero = v3_make(VR(0.0), VR(0.0), VR(0.0));
    v3 diffuse = zero;
    if (any(hitm)) {
        MatLanes ml = material_lanes(hit.mat, hitm);
        /* the diffuse factor: the models' albedo_row of the parameter block (Phong's kd O_d,
         * phong.cl; materials/spec.py) */
        diffuse = material_param_xyz(materials, &ml, MATERIAL_ALBEDO_ROW);
#if TESSERA_TEXTURES
        diffuse = textured_colour(materials, texels, texinfo, hit.mat, hitm, diffuse, hit.u, hit.v);
#endif
    }
    a->alpha += select(VR(0.0), VR(1.0), hitm);
    a->n = v3_add(a->n, v3_select(zero, N, hitm));
    a->albedo = v3_add(a->albedo, v3_select(zero, diffuse, hitm));
    if (k == 0) {
        a->depth = select(VR(REAL_MAX), hit.t * sqrt(v3_dot(d, d)), hitm);
        a->p = v3_select(zero, v3_madd(o, d, hit.t), hitm);
        a->obj = select(VM(-1), hit.prio, hitm);
        a->mat = select(VM(-1), hit.mat, hitm);
    }
}

/* The pixel means (count samples) of the packet's lanes. */
/* Lane l's passes go where store_packet puts its colour: pixel base + l for l < n (a list
 * of pixels), or with `block` (a tile's block) pixel at[l] for the lanes with at[l] >= 0. */
inline void passes_store(__global float* out, int base, int n, bool block, vmask at,
                         const PassAcc* a, int count) {
    vreal inv = VR(R(1.0) / (real)count);
    real f[11][TESSERA_PACKET];
    mask_t ob[TESSERA_PACKET], ma[TESSERA_PACKET];
    VSTORE(a->alpha * inv, 0, f[0]);
    VSTORE(a->depth, 0, f[1]);
    VSTORE(a->n.x * inv, 0, f[2]);
    VSTORE(a->n.y * inv, 0, f[3]);
    VSTORE(a->n.z * inv, 0, f[4]);
    VSTORE(a->albedo.x * inv, 0, f[5]);
    VSTORE(a->albedo.y * inv, 0, f[6]);
    VSTORE(a->albedo.z * inv, 0, f[7]);
    VSTORE(a->p.x, 0, f[8]);
    VSTORE(a->p.y, 0, f[9]);
    VSTORE(a->p.z, 0, f[10]);
    VSTORE(a->obj, 0, ob);
    VSTORE(a->mat, 0, ma);
    mask_t where[TESSERA_PACKET];
    VSTORE(at, 0, where);
    for (int l = 0; l < n; ++l) {
        int o = block ? (int)where[l] : base + l;
        if (o < 0) continue;
        __global float* px = out + (size_t)o * PASS_FLOATS;
        for (int c = 0; c < 11; ++c) px[c] = (float)f[c][l];
        px[11] = (float)ob[l];
        px[12] = (float)ma[l];
    }
}
#else
#define PASS_PARAM
#define PASS_ARG
#define PASS_OUT_PARAM
#define PASS_HIT_PARAM
#define PASS_HIT_ARG
#endif

/* _types.cl: scalar precision, feature-flag guards and the structs shared with the host
 * (mirrored by service/tessera/device/layout.py; a test compares sizeof/offsetof). */
#pragma OPENCL FP_CONTRACT OFF

/* Every feature flag must be defined to 0 or 1 by the host (device/program.py). */
/* (The shapes', lights' and materials' TESSERA_HAS_* flags are checked by the block generated
 * after this file from the registries, tessera/shapes/, tessera/lights/, tessera/materials/.) */
#if !defined(TESSERA_SHADOWS) ||                                                                     \
    !defined(TESSERA_REFLECTION) || !defined(TESSERA_REFRACTION) || !defined(TESSERA_MAX_DEPTH) ||   \
    !defined(TESSERA_SUPERSAMPLE) || !defined(TESSERA_USE_BVH) || !defined(TESSERA_CLAMP_BOUNCES) || \
    !defined(TESSERA_TEXTURES) || !defined(TESSERA_TRANSFORMS) || !defined(TESSERA_SPECULAR) ||      \
    !defined(TESSERA_DOUBLE) || !defined(TESSERA_THIN_LENS) || !defined(TESSERA_COURSE_TRANSMISSION) || \
    !defined(TESSERA_BVH_WIDTH)
#error "a TESSERA_* feature flag is missing: the host must define every flag to 0 or 1"
#endif

#if TESSERA_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real;
typedef double2 real2;
typedef double3 real3;
typedef double4 real4;
typedef long3 ireal3;
#define as_ireal3 as_long3
#define as_real3 as_double3
#define convert_real3 convert_double3
#define convert_ireal3 convert_long3
#define REAL_MAX DBL_MAX
#define REAL_TINY DBL_MIN
#else
typedef float real;
typedef float2 real2;
typedef float3 real3;
typedef float4 real4;
typedef int3 ireal3;
#define as_ireal3 as_int3
#define as_real3 as_float3
#define convert_real3 convert_float3
#define convert_ireal3 convert_int3
#define REAL_MAX FLT_MAX
#define REAL_TINY FLT_MIN
#endif
#define R(x) ((real)(x))

/* Packets: every work-item traces TESSERA_PACKET rays at once as OpenCL vectors (SIMD
 * lanes), so each object test, light loop and shading step is one vector instruction
 * stream; control flow branches only on whole-packet conditions (any / all lanes). */
#ifndef TESSERA_PACKET
#error "TESSERA_PACKET (8 or 16) must be defined by the host"
#endif
#define _CAT(a, b) a##b
#define CAT(a, b) _CAT(a, b)
#if TESSERA_DOUBLE
#define REAL_NAME double
#define MASK_NAME long
#else
#define REAL_NAME float
#define MASK_NAME int
#endif
typedef CAT(REAL_NAME, TESSERA_PACKET) vreal; /* one value per lane */
typedef CAT(MASK_NAME, TESSERA_PACKET) vmask; /* -1 (true) or 0 per lane; also lane ints */
typedef MASK_NAME mask_t;                     /* one lane of a vmask */
#define VLOAD CAT(vload, TESSERA_PACKET)
#define VSTORE CAT(vstore, TESSERA_PACKET)
#define CONVERT_VREAL CAT(CAT(convert_, REAL_NAME), TESSERA_PACKET)
#define CONVERT_VMASK CAT(CAT(convert_, MASK_NAME), TESSERA_PACKET)
#define AS_VMASK CAT(CAT(as_, MASK_NAME), TESSERA_PACKET)
#define AS_VREAL CAT(CAT(as_, REAL_NAME), TESSERA_PACKET)
#define VR(x) ((vreal)((real)(x)))
#define VM(x) ((vmask)(x))
/* A tile's packet is a block of PACKET_BW x PACKET_BH pixels (entry/render.cl). */
#define PACKET_BW 4
#define PACKET_BH (TESSERA_PACKET / PACKET_BW)
#if TESSERA_PACKET == 8
#define LANE_IDS ((vmask)(0, 1, 2, 3, 4, 5, 6, 7))
#elif TESSERA_PACKET == 16
#define LANE_IDS ((vmask)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
#else
#error "TESSERA_PACKET must be 8 or 16"
#endif

/* A 3-vector per lane (structure of arrays). */
typedef struct {
    vreal x, y, z;
} v3;

/* Shape, light and material type codes, SHAPE_<NAME>, LIGHT_<KIND> and MATERIAL_<MODEL>, are
 * generated from the registries (tessera/shapes/, tessera/lights/, tessera/materials/: CODES)
 * right after this file, and so are the Object flags OBJ_IDENTITY, OBJ_CAPPED, OBJ_SMOOTH and
 * OBJ_UV (tessera/abi/flags.py). */

/* A primitive. m0..m2: rows of the world->object affine map (camera-relative world).
 * p0: sphere (cx, cy, cz, r); box min (x, y, z, -); cylinder/cone (r, y0, y1, -);
 *     plane (nx, ny, nz, d) in world space with n.x = d;
 *     mesh (root node, first triangle, first attribute, -) as uint bits (mesh.cl).
 * p1: box max (x, y, z, -). */
typedef struct {
    float4 m0, m1, m2;
    float4 p0, p1;
    uint type;
    uint material;
    uint flags;
    uint pad;
} Object;

/* A material: its model (MATERIAL_<MODEL>, generated from tessera/materials/) and the
 * model's parameter block, packed on the host with the global coefficients and the ambient
 * light folded in (tessera/materials/<model>.py; kernels/shading/<model>.cl reads it), then
 * what every model has. */
#define MATERIAL_PARAMS 4
typedef struct {
    float4 param[MATERIAL_PARAMS]; /* the model's parameters */
    float4 reflective;             /* xyz: O_r */
    float4 transparent;            /* xyz: O_t; w: ior */
    float4 tex;                    /* x: repeat u, y: repeat v, z: blend, w: kd (to scale texels) */
    uint type;                     /* MATERIAL_<MODEL> */
    int texture;                   /* index into the texture table, -1: none */
    int tex_filter;                /* 0 nearest, 1 bilinear (texel centres), 2 bilinear (texel corners) */
    int pad;
} Material;

/* A light. pos: point/spot position (camera-relative), or for directional lights the unit
 * vector towards the light. atten: (c1, c2, c3) in scene-normalized units.
 * spot: (axis x, y, z, outer angle rad); spot2: (inner angle rad, penumbra rad, -, -). */
typedef struct {
    float4 pos;
    float4 color;
    float4 atten;
    float4 spot;
    float4 spot2;
    uint type;
    uint pad0, pad1, pad2;
} Light;

/* BVH node: bmin.w holds (as uint bits) the first child index (inner) or the first entry in
 * the object index list (leaf); bmax.w holds the object count (0 for inner nodes). */
typedef struct {
    float4 bmin;
    float4 bmax;
} BVHNode;

/* A texture in the shared texel buffer: offset of its first texel, width, height. */
typedef struct {
    uint offset;
    uint width;
    uint height;
    uint pad;
} TextureInfo;

/* Per-launch constants (camera basis, sizes, thresholds). */
typedef struct {
    float4 u, v, w;     /* camera basis; eye is the origin (camera-relative world) */
    float4 background;  /* xyz */
    float h;            /* tan(fov_y/2) */
    float aspect;       /* width / height */
    float weight_cutoff;/* rays with max weight below this are not traced */
    float pad0;
    uint width, height;
    uint n_objects;     /* non-plane objects (BVH or brute-force list) */
    uint n_planes;
    uint n_lights;
    uint n_nodes;
    uint max_depth; /* the scene's depth; TESSERA_MAX_DEPTH only bounds it (stack size) */
    uint shadows;   /* image.shadows (the generic variant tests it at run time) */
    float lens_radius;    /* thin lens (camera.aperture / S); 0: pinhole */
    float focal_distance; /* distance to the plane in focus along w (/ S) */
    uint samples;   /* image samples (any count with stratified sampling) */
    uint grid_n;    /* isqrt(samples): the n the host passes for the base pass */
    uint transmission; /* 1: the course's rule (O_t once per pass, no inside reflection) */
    uint pad1, pad2, pad3;
} Params;

/* The nearest hit of each lane, with everything shading needs recorded at the moment the
 * hit is accepted (the object is uniform across lanes then): no per-lane shape dispatch. */
typedef struct {
    vreal t;     /* REAL_MAX: no hit */
    vmask mat;   /* material index of the object hit */
    v3 n;        /* world normal, unnormalized, outward for closed shapes */
    vmask closed;/* the shape has an inside (refraction bends) */
    vmask prio;  /* tie priority of the object hit (dispatch.cl: object_prio) */
#if TESSERA_TEXTURES
    vreal u, v;  /* texture coordinates */
#endif
} Hit;

/* The smallest kernel a device must build before it renders: device/select.py builds it
   on each platform's CPU device when several platforms expose the host CPU, to keep the
   one whose compiler works here (a PoCL whose LLVM predates this CPU cannot build). */
__kernel void probe(__global float *out)
{
    out[get_global_id(0)] = 1.0f;
}

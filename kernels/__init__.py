"""OpenCL C sources of Tessera's kernels (data files; see tessera.device.program)."""

"""The bits of the kernel's ``Object.flags`` (kernels/common/_types.cl uses them by name)."""

from __future__ import annotations

OBJ_IDENTITY = 1  # params are already in world (camera-relative) space
OBJ_CAPPED = 2  # cylinder/cone caps; mesh: closed
OBJ_SMOOTH = 4  # mesh: interpolate vertex normals
OBJ_UV = 8  # mesh: per-corner (u, v) in the attribute records

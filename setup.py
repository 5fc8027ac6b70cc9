"""Build hook for the optional compiled CPU kernels (everything else is in pyproject.toml).

Each is a plain C extension (no torch headers, seconds to compile). They are
optional: without a C compiler the install still succeeds and the torch code takes
over. ``src.utils.kernels.KERNELS`` lists them, says which are built and in use, and
checks every call into them (docs/kernels.md).
"""
import sys

from setuptools import Extension, setup

if sys.platform == "win32":
    compile_args = ["/O2"]
else:
    # No -ffast-math: the kernel must round like the torch path (signed zeros, NaN, no FMA
    # contraction); -fno-trapping-math and -fno-math-errno change no result, they let loops vectorise.
    compile_args = ["-O3", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=off", "-std=gnu99", "-pthread"]

KERNELS = {
    "src.structured_light._decode_kernel": "src/structured_light/_decode_kernel.c",  # 8-bit scan decoding
    "src.simulate._sensor_kernel": "src/simulate/_sensor_kernel.c",  # digital twin: exposure, noise, quantisation
    "src.simulate._heightfield_kernel": "src/simulate/_heightfield_kernel.c",  # digital twin: height-field ray casting
    "src.simulate._shading_kernel": "src/simulate/_shading_kernel.c",  # digital twin: materials, GGX, projector coordinate
    "src.simulate._shapes_kernel": "src/simulate/_shapes_kernel.c",  # digital twin: the object families' height fields
}

setup(
    ext_modules=[
        Extension(
            name,
            [source],
            extra_compile_args=compile_args,
            extra_link_args=[] if sys.platform == "win32" else ["-pthread"],
            depends=["src/structured_light/_parallel.h", "src/simulate/_border_sampling.h"],  # shared headers
            optional=True,
        )
        for name, source in KERNELS.items()
    ]
)

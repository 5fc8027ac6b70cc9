"""Build hook for the optional compiled decoder (everything else is in pyproject.toml).

``src/structured_light/_decode_kernel.c`` is a plain C extension (no torch headers, a
second to compile). It is optional: without a C compiler the install still succeeds
and ``decode_sequence`` uses its torch path (``structured_light.decode.native_available``).
"""
import sys

from setuptools import Extension, setup

if sys.platform == "win32":
    compile_args = ["/O2"]
else:
    # No -ffast-math: the kernel must round like the torch path (signed zeros, NaN, no FMA
    # contraction); -fno-trapping-math and -fno-math-errno change no result, they let loops vectorise.
    compile_args = ["-O3", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=off", "-std=c99", "-pthread"]

setup(
    ext_modules=[
        Extension(
            "src.structured_light._decode_kernel",
            ["src/structured_light/_decode_kernel.c"],
            extra_compile_args=compile_args,
            extra_link_args=[] if sys.platform == "win32" else ["-pthread"],
            optional=True,
        )
    ]
)

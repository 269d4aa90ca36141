"""The one thing pyproject.toml cannot say: the C extension of the controller's kernels
(rakcd/compiled/_kernels.c), compiled at install (``pip install``, editable or not)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension(
    "rakcd.compiled._kernels", ["rakcd/compiled/_kernels.c"],
    # no fused multiply-add and no fast-math: the reference's rounding, operation for operation
    extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra", "-Wno-unused-parameter"],
)])

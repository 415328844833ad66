"""The ``compress`` config section (validated by :func:`btfrig.config.load_config`)."""

from __future__ import annotations

from btfrig.config import Field, Section, register_section

__all__ = ["COMPRESS_SECTION"]


def _check(data, fail):
    from btfrig.compress.codecs import BTF_ENCODING_METHODS  # noqa: PLC0415

    if data["method"] not in BTF_ENCODING_METHODS:
        fail("method", f"unknown method {data['method']!r} (one of {sorted(BTF_ENCODING_METHODS)})")


COMPRESS_SECTION = Section({
    "method": Field(str, default="pvpca", doc="pvpca | fullpca | clusterpca | pvcluster | dfmf"),
    "components": Field(int, default=16, range=(1, 4096), doc="components (per slot / per cluster / per channel)"),
    "error_target": Field(float, default=None, nullable=True, range=(0.0, None),
                          doc="RMSE per value, reflectance units: fewer components where the data allows"),
    "dtype": Field(str, default="float16", choices=("float16", "float32"), doc="storage of components and weights"),
    "transform": Field(str, default="linear", choices=("linear", "log"), doc="pvpca: PCA of x or of log(x + 1e-5)"),
    "clusters": Field(int, default=32, range=(1, 65535), doc="clusterpca / pvcluster: clusters"),
    "export": Field(str, default=None, nullable=True, choices=(None, "ubo2014"), doc="also export a Bonn .btf"),
}, doc="How normtexture stacks are compressed into BTF files.", check=_check)

register_section("compress", COMPRESS_SECTION)

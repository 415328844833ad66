"""btfrig.compress: BTF codecs, BTF files and evaluation (knows nothing of hardware).

- :mod:`~btfrig.compress.codecs`: ``encode(stack_or_array, method=..., **options) -> Encoded``
  (an option the codec does not take is refused), ``decoder(encoded)`` (``texture(v, l)``,
  ``texels(v, l, t)``), the ``BTF_ENCODING_METHODS`` registry: ``pvpca`` (per-view PCA),
  ``fullpca`` (full-matrix PCA, Dask out of core), ``clusterpca`` (per-cluster PCA of ABRDFs),
  ``pvcluster`` (per-view clustered PCA), ``dfmf`` (Bonn DFMF). The codec modules import only
  :mod:`~btfrig.compress.codecbase` (``Encoded``, the codec protocol, storage helpers) and
  :mod:`~btfrig.compress.source` (the input adapter); the registry imports them.
- :mod:`~btfrig.compress.btffile`: native ``.btfz`` files (``write_btf``, ``save_btf``,
  ``read_btf`` (large files memory-mapped), ``verify_btf``, ``open_btf``);
  :mod:`~btfrig.compress.btfstream`: ``compress_to_btf`` (per-view PCA streamed into the file one view
  slot at a time); :mod:`~btfrig.compress.ubo2014`: Bonn ``.btf`` export/import.
- :mod:`~btfrig.compress.evaluate`: the :class:`BTF` object (``texture``, ``eval`` with
  ``interp="nearest" | "nearest4" | "barycentric"``); ``btfrig.open(path)`` returns one.
- :mod:`~btfrig.compress.metrics`: RMSE, PSNR (explicit data range), SSIM on tone-mapped images.

The hard woven test material its tests and benchmarks use is :mod:`btfrig.testing.woven`.

May import: the bottom modules only (it reads stacks through ``btfrig.stackformat``); never
``rig``, ``sim``, ``acquisition``, ``postprocess`` or ``pipeline``.
"""

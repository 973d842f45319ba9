"""ONNX export of FSD: the network stages as ONNX graphs, the data-dependent steps as host code between them.

``export_fsd(model, run_config, out_dir)`` writes one graph per stage plus ``manifest.json``;
:class:`fsd.export.runtime.OnnxDetector` runs them with onnxruntime (``fsd.load(DIR)``,
``fsd detect --backend onnxruntime``). See ``docs/deploy.md`` for which step runs where, and why.
"""

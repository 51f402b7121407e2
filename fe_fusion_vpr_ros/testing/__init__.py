"""Test and benchmark support: synthetic inputs and slow reference implementations.

The test suite (``test/``) and the benchmarks (``bench/``) share these generators, so a
benchmark measures what the tests check, on the same data. Nothing in the package
imports them (``test/test_package_layers.py`` checks that), and none imports rclpy.

- :mod:`~fe_fusion_vpr_ros.testing.synthetic_routes`: place descriptors with the structure
  of a driven route, and noisy revisits (database and pipeline tests and benchmarks);
- :mod:`~fe_fusion_vpr_ros.testing.evt3_reference`: a word-by-word EVT 3.0 decoder and a
  sensor-like EVT 3.0 stream (the decoder tests and the events benchmark);
- :mod:`~fe_fusion_vpr_ros.testing.textured_inputs`: textured frames and their event
  frames, normalized as network inputs (network tests);
- :mod:`~fe_fusion_vpr_ros.testing.training_inputs`: a textured corridor driven in
  passes, as training samples (training tests and the torchrun worker);
- :mod:`~fe_fusion_vpr_ros.testing.two_view_scenes`: synthetic two-camera scenes with a
  known relative pose (relative-pose tests and bench);
- :mod:`~fe_fusion_vpr_ros.testing.simulated_drives`: simulated drives written as bags
  once per set of parameters (the ``simulated_drive`` fixture of ``test/conftest.py``).

The submodules are imported one by one (``from fe_fusion_vpr_ros.testing.synthetic_routes
import synthetic_route``): this package itself imports none of them, so asking for the
numpy-only ones does not load torch.
"""

from __future__ import annotations

__all__: list[str] = []

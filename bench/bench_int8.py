"""Benchmark: what post-training int8 quantization of the network would buy, against issue 14's bound.

The experiment behind issue 14's verdict on CPUs without bf16 units, on the demo's data:
after ``fe-fusion-vpr demo --out DIR``, for each of the demo's checkpoints that
``--networks`` names (default: untrained and trained), the network's OpenVINO export
(:func:`~fe_fusion_vpr_ros.network.runtime_export.load_or_export`) has its backbone
(TSFE-Net + MSF-Net, ~99% of the FLOPs) quantized to int8 by NNCF's post-training
quantization (``nncf.quantize``, default performance preset: symmetric int8 weights per
channel and activations per tensor), calibrated on the keyframes of the
demo's training daytime drive. NetVLAD and DRW-Net stay fp32. With ``--accuracy-control
MAX_DROP`` a second int8 network comes from ``nncf.quantize_with_accuracy_control``, which
puts the layers that cost the most accuracy back in fp32 until the mean descriptor cosine
to fp32 on keyframes of the demo's validation night drive is within MAX_DROP of 1. It then
measures, in one process:

- **latency** (batch 1, ``--threads`` threads, interleaved rounds): the fp32 backbone, the
  int8 backbones and the fp32 aggregation, each alone;
- **descriptor cosine to fp32** on the held-out sunset and night keyframes, for int8 and for
  ``bf16_frozen`` (the bound issue 14 sets: "within the accuracy bound of the existing bf16
  path"). On a CPU without bf16 units torch emulates bf16 arithmetic: slow, but the
  numbers are bf16's;
- **Recall@N and F1-max on the demo** (its own evaluation: held-out daytime map, sunset
  and night queries) with the ``openvino`` fp32 path and with the int8 backbone.

NNCF is not a dependency of the package; this benchmark needs it (``pip install
nncf==3.4.0``) and says so otherwise. The int8 network is not an inference path of the
package: see ``bench/results/bench_int8.md`` for why.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _common import command_line, cpu_kind, isa_flags, machine_header, write_results
from bench_demo_paths import finished_demo

from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.network import DescriptorExtractor
from fe_fusion_vpr_ros.network.checkpoint import model_fingerprint
from fe_fusion_vpr_ros.network.inference import OPTIMIZATIONS
from fe_fusion_vpr_ros.network.model import FEFusionNet

# _compile_latency: the package's CPU settings (one stream, LATENCY hint), so the parts time as the paths run them.
from fe_fusion_vpr_ros.network.runtime_export import OpenVINONetwork, _compile_latency, load_or_export
from fe_fusion_vpr_ros.pipeline import Keyframe, PipelineConfig, network_inputs
from fe_fusion_vpr_ros.recordings import GeoReference, open_recording, replay_bag

Pair = tuple[np.ndarray, np.ndarray]  # (1, 1, H, W) frame and (1, 2, H, W) events, float32


@functools.cache
def _drive_keyframes(bag: Path, spacing_m: float) -> tuple[Keyframe, ...]:
    """One keyframe per ``spacing_m`` of a demo drive (the demo's own keyframe rule); each drive is replayed once."""
    topics, ingestion = open_recording(bag, demo.GROUND_TRUTH, PipelineConfig.distance_keyframes(spacing_m),
                                       GeoReference())
    return tuple(replay_bag(bag, ingestion, topics, reference=GeoReference()))


def _keyframe_inputs(bag: Path, spacing_m: float, extractor: DescriptorExtractor) -> list[Pair]:
    """The network inputs of :func:`_drive_keyframes`, preprocessed for ``extractor``'s model."""
    return [(frame[None].astype(np.float32), events[None].astype(np.float32))
            for _, frame, events in network_inputs(_drive_keyframes(bag, spacing_m), extractor.config)]


def _with_batch(model: Any, batch: int) -> Any:
    """A copy of an OpenVINO backbone with batch ``batch`` (-1: dynamic); NNCF quantizes static shapes."""
    model = model.clone()
    shape = model.inputs[0].get_partial_shape()
    height, width = shape[2].get_length(), shape[3].get_length()
    model.reshape({model.inputs[0]: [batch, 1, height, width], model.inputs[1]: [batch, 2, height, width]})
    return model


def _quantized(network: OpenVINONetwork, calibration: Sequence[Pair]) -> OpenVINONetwork:
    """``network`` with its backbone quantized to int8 by NNCF, calibrated on ``calibration``."""
    import nncf
    quantized = nncf.quantize(_with_batch(network.backbone, 1), nncf.Dataset(list(calibration)),
                              subset_size=len(calibration))
    return OpenVINONetwork(_with_batch(quantized, -1), network.aggregation, path=network.path, exported=False)


def _accuracy_controlled(network: OpenVINONetwork, calibration: Sequence[Pair], validation: Sequence[Pair],
                         max_drop: float, threads: int) -> OpenVINONetwork:
    """``network`` quantized by NNCF with accuracy control: layers back in fp32 until the metric is within ``max_drop``.

    The metric is the mean cosine of the descriptors (through the fp32 aggregation) to the
    fp32 network's on ``validation``: 1.0 for the fp32 model itself.
    """
    import nncf
    backbone = _with_batch(network.backbone, 1)
    aggregation = network.aggregation.clone()
    aggregation.reshape({port: result.get_partial_shape()
                         for port, result in zip(aggregation.inputs, backbone.outputs, strict=True)})
    aggregation_request = _compile_latency(aggregation, 'f32', threads).create_infer_request()

    def descriptors(compiled: Any, pairs: Sequence[Pair]) -> np.ndarray:
        request, rows = compiled.create_infer_request(), []
        for pair in pairs:
            request.infer(list(pair))
            aggregation_request.infer([request.get_output_tensor(i).data.copy() for i in range(len(compiled.outputs))])
            rows.append(aggregation_request.get_output_tensor(0).data.copy()[0])
        return np.stack(rows)

    reference = descriptors(_compile_latency(backbone, 'f32', threads), validation)
    quantized = nncf.quantize_with_accuracy_control(
        backbone, nncf.Dataset(list(calibration)), nncf.Dataset(list(validation)),
        validation_fn=lambda compiled, pairs: float(_cosines(reference, descriptors(compiled, list(pairs))).mean()),
        max_drop=max_drop, drop_type=nncf.DropType.ABSOLUTE, subset_size=len(calibration))
    return OpenVINONetwork(_with_batch(quantized, -1), network.aggregation, path=network.path, exported=False)


def _register(path: str, networks: dict[str, OpenVINONetwork]) -> str:
    """Inference path ``path`` (in OPTIMIZATIONS, this process only): the ``networks`` entry of the model."""
    def build_path(model: FEFusionNet) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        network = networks[model_fingerprint(model.config, model.state_dict())]
        compiled: dict[int, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {}

        def run(frame: torch.Tensor, events: torch.Tensor) -> torch.Tensor:
            batch = frame.shape[0]
            if batch not in compiled:
                compiled[batch] = network.compile(batch, 'f32', torch.get_num_threads())
            return torch.from_numpy(compiled[batch](frame.numpy(), events.numpy()))
        return run
    OPTIMIZATIONS[path] = build_path  # type: ignore[assignment]
    return path


def _cosines(reference: np.ndarray, other: np.ndarray) -> np.ndarray:
    return (reference * other).sum(1) / np.linalg.norm(reference, axis=1) / np.linalg.norm(other, axis=1)


def _descriptors(extractor: DescriptorExtractor, pairs: Sequence[Pair]) -> np.ndarray:
    return np.concatenate([extractor(frame, events).numpy() for frame, events in pairs])


def _latencies(network: OpenVINONetwork, backbones: dict[str, Any], pair: Pair, threads: int,
               rounds: int) -> dict[str, list[float]]:
    """Batch-1 ms of each backbone and of the fp32 aggregation, interleaved rounds after a warm-up."""
    requests = {name: _compile_latency(_with_batch(model, 1), 'f32', threads).create_infer_request()
                for name, model in backbones.items()}
    first = next(iter(requests.values()))
    maps = [first.infer(list(pair))[output] for output in first.model_outputs]
    aggregation = network.aggregation.clone()
    aggregation.reshape({port: list(m.shape) for port, m in zip(aggregation.inputs, maps, strict=True)})
    requests['aggregation fp32'] = _compile_latency(aggregation, 'f32', threads).create_infer_request()
    times: dict[str, list[float]] = {name: [] for name in requests}
    for round_index in range(rounds + 3):
        for name, request in requests.items():
            started = time.perf_counter()
            request.infer(maps if name == 'aggregation fp32' else list(pair))
            if round_index >= 3:  # warm-up rounds not counted
                times[name].append(1000 * (time.perf_counter() - started))
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('demo_output', type=Path, help='the --out directory of a finished demo run')
    parser.add_argument('--seed', type=int, default=7, help='world seed of the demo run (--seed of the demo)')
    parser.add_argument('--calibration-spacing', type=float, default=8.0,
                        help='one calibration keyframe per this many metres of the training daytime drive')
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--rounds', type=int, default=20, help='timed rounds per part')
    parser.add_argument('--accuracy-control', type=float, default=0.0, metavar='MAX_DROP',
                        help='also quantize with accuracy control (nncf.quantize_with_accuracy_control) until the mean '
                        'descriptor cosine to fp32 on the validation night drive is within MAX_DROP of 1 (about 15 min '
                        'per network on 2 cores); 0 = skip')
    parser.add_argument('--networks', default='untrained,trained', help="the demo's checkpoints to use")
    parser.add_argument('--output', type=Path, default=None, help='also write the report here')
    args = parser.parse_args(argv)
    try:
        import nncf  # noqa: F401
    except ImportError:
        print('bench_int8 needs NNCF, which the package does not depend on: pip install nncf==3.4.0', file=sys.stderr)
        return 2
    command = command_line(__file__, argv)
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    load_before = os.getloadavg()
    summary, demo_args, bags = finished_demo(args.demo_output, args.seed)
    variants = {'int8 (NNCF)': {}} | ({'int8, accuracy control (NNCF)': {}} if args.accuracy_control else {})
    paths = {name: _register(f'bench_int8_{index}', networks)
             for index, (name, networks) in enumerate(variants.items())}
    accuracy = ['| network | path | query | keyframes | cosine to fp32, mean | min |', '|---|---|---|---:|---:|---:|']
    recall = ['| network | path | query | queries | R@1 | R@5 | R@10 | F1-max |',
              '|---|---|---|---:|---:|---:|---:|---:|']
    timing: list[str] = []
    calibration_count = 0
    with tempfile.TemporaryDirectory(prefix='bench_int8-') as scratch:
        for network_name in args.networks.split(','):
            checkpoint = summary['checkpoints'][network_name]
            fp32 = DescriptorExtractor.from_checkpoint(checkpoint, optimization='openvino')
            calibration = _keyframe_inputs(bags[('train', 'daytime')], args.calibration_spacing, fp32)
            calibration_count = len(calibration)
            network = load_or_export(fp32.model, fp32.config.input.height, fp32.config.input.width)
            variants['int8 (NNCF)'][fp32.fingerprint] = _quantized(network, calibration)
            if args.accuracy_control:
                validation = _keyframe_inputs(bags[('validation', 'night')], demo_args.spacing, fp32)
                validation = validation[::max(1, len(validation) // 20)]
                variants['int8, accuracy control (NNCF)'][fp32.fingerprint] = _accuracy_controlled(
                    network, calibration, validation, args.accuracy_control, args.threads)
            extractors = {'bf16_frozen': DescriptorExtractor.from_checkpoint(checkpoint, optimization='bf16_frozen')}
            extractors |= {name: DescriptorExtractor.from_checkpoint(checkpoint, optimization=path)
                           for name, path in paths.items()}
            for condition in demo.QUERIES:
                pairs = _keyframe_inputs(bags[('test', condition)], demo_args.spacing, fp32)
                reference = _descriptors(fp32, pairs)
                for path_name, extractor in extractors.items():
                    cosine = _cosines(reference, _descriptors(extractor, pairs))
                    accuracy.append(f'| {network_name} | {path_name} | {condition} | {len(pairs)} | '
                                    f'{cosine.mean():.4f} | {cosine.min():.4f} |')
            # No Recall@N for bf16_frozen: without bf16 units it is emulated, minutes per drive.
            del extractors['bf16_frozen']
            for path_name, extractor in {'openvino (fp32)': fp32, **extractors}.items():
                report, _, _ = demo.evaluate_held_out(network_name, extractor, bags, demo_args,
                                                      Path(scratch) / f'{network_name}-{path_name}')
                for condition, metrics in report[network_name].items():
                    recall.append(f'| {network_name} | {path_name} | {condition} | {metrics["queries"]} | '
                                  f'{metrics["recall@1"]:.3f} | {metrics["recall@5"]:.3f} | '
                                  f'{metrics["recall@10"]:.3f} | {metrics["f1_max"]:.3f} |')
            backbones = {'backbone fp32': network.backbone}
            backbones |= {f'backbone {name}': networks[fp32.fingerprint].backbone
                          for name, networks in variants.items()}
            times = _latencies(network, backbones, calibration[0], args.threads, args.rounds)
            base = statistics.median(times['backbone fp32'])
            timing.append(f'- {network_name}: ' + ', '.join(
                f'{name} p50 {statistics.median(values):.1f} ms (p90 {np.percentile(values, 90):.1f}'
                + (f', {base / statistics.median(values):.2f}x fp32)' if name.startswith('backbone int8') else ')')
                for name, values in times.items()))
    text = '\n'.join([
        '# bench_int8: post-training int8 quantization of the backbone (NNCF), on the demo',
        '', f'Command: `{command}`', '',
        machine_header(cpu_kind(), f'{os.cpu_count()} CPUs', f'{isa_flags()}; {args.threads} threads; '
                       f'load average {load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after; '
                       f'{time.perf_counter() - started:.0f} s. '
                       f'Calibration: {calibration_count} keyframes of the training daytime drive (one per '
                       f'{args.calibration_spacing:g} m); evaluation: the held-out drives.'),
        '', '## Latency (batch 1)', '', *timing,
        '', '## Descriptor cosine to the fp32 path (openvino), held-out keyframes', '', *accuracy,
        '', '## Demo Recall@N (held-out daytime map, correct within the demo radius)', '', *recall, ''])
    write_results(args.output, text, keep_notes=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Index types of the place database: a registry from a name to a FAISS recipe.

Every type searches L2-normalized descriptors by inner product (cosine similarity) and
supports exclusion through FAISS ``IDSelector`` objects, so excluded places are skipped
inside the search rather than filtered from a truncated result.

- ``exact`` (default): ``IndexFlatIP``, brute force. Exact, no training, 4 bytes per
  dimension per place, and a search time that grows with the map; right for a lab loop or
  a campus (say < 100k places at 4096-d).
- ``hnsw``: ``IndexHNSWFlat`` graph. Fast queries at high recall, no training, but keeps
  full vectors plus ``2*m`` links per place; right for large maps that fit in RAM.
- ``ivfpq``: inverted lists of product-quantized codes. ``pq_m`` bytes per place (with
  ``nbits=8``), so multi-million maps fit in little memory, at lower recall; needs
  training descriptors. ``rerank=R`` (> 0) keeps an 8-bit scalar-quantized copy too
  (1 byte per dimension) and re-scores the ``R * k`` best PQ candidates with it
  (FAISS ``Refine(SQ8)``): most of the recall back at a quarter of the flat memory.

``pca_dim`` (approximate types) prepends a FAISS PCA trained on the training
descriptors, then re-normalizes, so similarities stay cosines in the reduced space. A
checkpoint with its own PCA-whitening outputs reduced descriptors instead, and the
database simply has that smaller ``dimension``. Latency, memory and recall of each type
at 10k to 1M places are in ``bench/results/bench_database.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import faiss

from fe_fusion_vpr_ros.database.errors import DatabaseError, IncompatibleDatabaseError
from msg_adapters.registry import lookup

__all__ = ['INDEX_TYPES', 'IndexSpec', 'IndexType', 'build_index', 'drop_training_state', 'index_type',
           'load_allocation_bytes', 'merge_index', 'search_parameters']

_RECONSTRUCT_ROWS = 65536


@dataclass(frozen=True)
class IndexType:
    """How to build, search and merge one kind of FAISS index."""

    description: str
    #: every accepted parameter and its default (all integers; 0 disables ``pca_dim``)
    defaults: Mapping[str, int]
    #: parameters that only affect searching, so they may change on a loaded database
    search_time: frozenset[str]
    #: FAISS ``index_factory`` string for the (possibly PCA-reduced) dimension
    factory: Callable[[Mapping[str, int]], str]
    #: FAISS search parameters of the innermost index, given an optional selector
    parameters: Callable[[Mapping[str, int], Any], faiss.SearchParameters | None]
    #: training descriptors needed (0 = none)
    min_training: Callable[[Mapping[str, int]], int]


def _exact_parameters(_: Mapping[str, int], selector: Any) -> faiss.SearchParameters | None:
    return None if selector is None else faiss.SearchParameters(sel=selector)


def _hnsw_parameters(params: Mapping[str, int], selector: Any) -> faiss.SearchParameters:
    if selector is None:
        return faiss.SearchParametersHNSW(efSearch=params['ef_search'])
    return faiss.SearchParametersHNSW(efSearch=params['ef_search'], sel=selector)


def _ivf_parameters(params: Mapping[str, int], selector: Any) -> faiss.SearchParameters:
    if selector is None:
        return faiss.SearchParametersIVF(nprobe=params['nprobe'])
    return faiss.SearchParametersIVF(nprobe=params['nprobe'], sel=selector)


def _ivfpq_factory(params: Mapping[str, int]) -> str:
    # 'np': no polysemous training (minutes of annealing for codes this index never uses)
    factory = f'IVF{params["nlist"]},PQ{params["pq_m"]}x{params["nbits"]}np'
    return factory + (',Refine(SQ8)' if params['rerank'] else '')


INDEX_TYPES: dict[str, IndexType] = {
    'exact': IndexType(
        description='brute-force inner product (IndexFlatIP); exact',
        defaults={}, search_time=frozenset(),
        factory=lambda params: 'Flat',
        parameters=_exact_parameters,
        min_training=lambda params: 0),
    'hnsw': IndexType(
        description='HNSW graph over full vectors (IndexHNSWFlat); fast, high recall',
        defaults={'m': 32, 'ef_construction': 128, 'ef_search': 128, 'pca_dim': 0},
        search_time=frozenset({'ef_search'}),
        factory=lambda params: f'HNSW{params["m"]},Flat',
        parameters=_hnsw_parameters,
        min_training=lambda params: 0),
    'ivfpq': IndexType(
        description='inverted lists of product-quantized codes (IndexIVFPQ); compact',
        defaults={'nlist': 1024, 'pq_m': 64, 'nbits': 8, 'nprobe': 32, 'pca_dim': 0, 'rerank': 0},
        search_time=frozenset({'nprobe'}),
        factory=_ivfpq_factory,
        parameters=_ivf_parameters,
        min_training=lambda params: max(params['nlist'], 1 << params['nbits'])),
}


def index_type(kind: str) -> IndexType:
    """Look up an index type; an unknown name raises DatabaseError listing the valid ones."""
    return lookup(INDEX_TYPES, kind, what='index type', error=DatabaseError)


@dataclass(frozen=True)
class IndexSpec:
    """An index type and its complete parameters (defaults filled in), as in the manifest."""

    kind: str = 'exact'
    params: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        recipe = index_type(self.kind)
        unknown = sorted(set(self.params) - set(recipe.defaults))
        if unknown:
            valid = ', '.join(sorted(recipe.defaults)) or 'none'
            msg = f'index type {self.kind!r}: unknown parameter(s) {unknown}; valid parameters: {valid}'
            raise DatabaseError(msg)
        merged = {**recipe.defaults, **self.params}
        for name, value in merged.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                msg = f'index type {self.kind!r}: parameter {name} must be an integer >= 0, got {value!r}'
                raise DatabaseError(msg)
        object.__setattr__(self, 'params', merged)

    @property
    def factory_string(self) -> str:
        """The FAISS ``index_factory`` description of this index."""
        pca_dim = self.params.get('pca_dim', 0)
        prefix = f'PCA{pca_dim},L2norm,' if pca_dim else ''
        return prefix + index_type(self.kind).factory(self.params)

    @property
    def min_training(self) -> int:
        """How many training descriptors creating this index needs (0: none)."""
        needed = index_type(self.kind).min_training(self.params)
        return max(needed, self.params.get('pca_dim', 0))

    @property
    def keeps_vectors(self) -> bool:
        """Whether the index stores the descriptors themselves (exact, hnsw without ``pca_dim``), so they read back."""
        return self.kind in ('exact', 'hnsw') and not self.params.get('pca_dim')

    def with_search_params(self, **changes: int) -> IndexSpec:
        """A copy with search-time parameters changed (e.g. ``ef_search``, ``nprobe``)."""
        allowed = index_type(self.kind).search_time
        refused = sorted(set(changes) - allowed)
        if refused:
            msg = (f'index type {self.kind!r}: {refused} cannot change after building; '
                   f'search-time parameters: {", ".join(sorted(allowed)) or "none"}')
            raise DatabaseError(msg)
        return IndexSpec(kind=self.kind, params={**self.params, **changes})


def load_allocation_bytes(spec: IndexSpec) -> int:
    """The largest buffer FAISS builds while reading an index of ``spec`` that its file does not hold.

    Only ``ivfpq`` has one: the precomputed table of nlist x pq_m x 2^nbits floats, which
    FAISS skips past ``precomputed_table_max_bytes`` (2 GiB), so that caps it. A reader
    bounding FAISS's allocations by the file's size must allow this much more.
    """
    if spec.kind != 'ivfpq':
        return 0
    table = spec.params['nlist'] * spec.params['pq_m'] * (1 << min(spec.params['nbits'], 24)) * 4
    # FAISS requires the table strictly below its cap: one float more.
    return min(table, int(faiss.cvar.precomputed_table_max_bytes)) + 4


def build_index(spec: IndexSpec, dimension: int) -> faiss.Index:
    """Create the empty (untrained where training is needed) FAISS index of ``spec``."""
    inner_dimension = spec.params.get('pca_dim', 0) or dimension
    if inner_dimension > dimension:
        msg = f'index type {spec.kind!r}: pca_dim {inner_dimension} exceeds the dimension {dimension}'
        raise DatabaseError(msg)
    pq_m = spec.params.get('pq_m')
    if pq_m is not None and (pq_m == 0 or inner_dimension % pq_m):
        msg = (f'index type {spec.kind!r}: pq_m {pq_m} must divide the indexed dimension '
               f'{inner_dimension}')
        raise DatabaseError(msg)
    try:
        index = faiss.index_factory(dimension, spec.factory_string, faiss.METRIC_INNER_PRODUCT)
    except RuntimeError as err:
        msg = f'index type {spec.kind!r}: FAISS cannot build {spec.factory_string!r}: {err}'
        raise DatabaseError(msg) from err
    leaf = _leaf(index)
    if isinstance(leaf, faiss.IndexHNSW):
        leaf.hnsw.efConstruction = spec.params['ef_construction']
        leaf.hnsw.efSearch = spec.params['ef_search']
    return index


def drop_training_state(index: faiss.Index) -> None:
    """Free what training leaves behind that searching never reads.

    A FAISS ``PCAMatrix`` keeps the full eigenvector basis it was trained from next to the
    projection it applies: for 32768-d descriptors trained on 2,000 samples that is 262 MB
    on top of the 64 MB projection, in memory and in every saved file.
    """
    index = faiss.downcast_index(index)
    if isinstance(index, faiss.IndexPreTransform):
        for position in range(index.chain.size()):
            transform = faiss.downcast_VectorTransform(index.chain.at(position))
            if isinstance(transform, faiss.PCAMatrix):
                transform.PCAMat.clear()
        drop_training_state(index.index)


def _leaf(index: faiss.Index) -> faiss.Index:
    """The index that holds the searched codes, below any pre-transform or refinement."""
    index = faiss.downcast_index(index)
    if isinstance(index, faiss.IndexPreTransform):
        return _leaf(index.index)
    if isinstance(index, faiss.IndexRefine):
        return _leaf(index.base_index)
    return index


def search_parameters(spec: IndexSpec, index: faiss.Index, selector: Any) -> faiss.SearchParameters | None:
    """Search parameters for ``index`` with ``selector``, nested as its wrappers need."""
    leaf_parameters = index_type(spec.kind).parameters(spec.params, selector)
    if leaf_parameters is None:
        return None
    return _wrap_parameters(faiss.downcast_index(index), leaf_parameters, spec.params.get('rerank', 0))


def _wrap_parameters(index: faiss.Index, leaf: faiss.SearchParameters, rerank: int) -> faiss.SearchParameters:
    if isinstance(index, faiss.IndexPreTransform):
        inner = _wrap_parameters(faiss.downcast_index(index.index), leaf, rerank)
        return faiss.SearchParametersPreTransform(index_params=inner)
    if isinstance(index, faiss.IndexRefine):
        inner = _wrap_parameters(faiss.downcast_index(index.base_index), leaf, rerank)
        return faiss.IndexRefineSearchParameters(k_factor=float(max(rerank, 1)), base_index_params=inner)
    return leaf


def merge_index(target: faiss.Index, source: faiss.Index) -> None:
    """Append all vectors of ``source`` to ``target`` (same recipe and training), in order.

    Inverted-file and flat-code indexes move their codes with ``merge_from`` (on a clone,
    which it consumes, so ``source`` is left intact); HNSW storage is reconstructed exactly
    and added, which links the new places into the graph. Pre-transforms and refinement
    wrappers are walked through: their parts are merged, then their counts updated.
    """
    target, source = faiss.downcast_index(target), faiss.downcast_index(source)
    if isinstance(target, faiss.IndexPreTransform):
        merge_index(target.index, source.index)
        target.ntotal = target.index.ntotal
    elif isinstance(target, faiss.IndexRefine):
        merge_index(target.base_index, source.base_index)
        merge_index(target.refine_index, source.refine_index)
        target.ntotal = target.base_index.ntotal
    elif isinstance(target, faiss.IndexIVF):
        target.merge_from(faiss.clone_index(source), target.ntotal)
    elif isinstance(target, faiss.IndexHNSW):
        storage = faiss.downcast_index(source.storage)
        for start in range(0, storage.ntotal, _RECONSTRUCT_ROWS):
            target.add(storage.reconstruct_n(start, min(_RECONSTRUCT_ROWS, storage.ntotal - start)))
    elif isinstance(target, faiss.IndexFlatCodes):
        target.merge_from(faiss.clone_index(source), 0)  # flat ids are positions: no offset
    else:
        msg = f'cannot append to a {type(target).__name__} index'
        raise IncompatibleDatabaseError(msg)

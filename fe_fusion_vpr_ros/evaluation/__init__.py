"""Place-recognition metrics of the paper: Recall@N, precision-recall curve, F1-max.

:mod:`.metrics` computes them from ranked ids and positions; :mod:`.retrieval` queries a
place database with a traverse and scores it, or scores any matcher's ranking
(the SAD baseline, sequence matching) the same way.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.evaluation.comparison import MatcherScores, compare_matchers, descriptor_differences
from fe_fusion_vpr_ros.evaluation.metrics import (
    PrecisionRecall,
    positives_within,
    precision_recall,
    recall_at_n,
)
from fe_fusion_vpr_ros.evaluation.retrieval import (
    RetrievalEvaluation,
    evaluate_retrieval,
    map_positions,
    rank_database,
    score_rankings,
)

__all__ = ['MatcherScores', 'PrecisionRecall', 'RetrievalEvaluation', 'compare_matchers', 'descriptor_differences',
           'evaluate_retrieval', 'map_positions', 'positives_within', 'precision_recall', 'rank_database',
           'recall_at_n', 'score_rankings']

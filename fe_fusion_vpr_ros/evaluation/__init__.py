"""Place-recognition metrics of the paper: Recall@N, precision-recall curve, F1-max."""

from __future__ import annotations

from fe_fusion_vpr_ros.evaluation.metrics import (
    PrecisionRecall,
    positives_within,
    precision_recall,
    recall_at_n,
)

__all__ = ['PrecisionRecall', 'positives_within', 'precision_recall', 'recall_at_n']

# Training settings of `fe-fusion-vpr train` (fe_fusion_vpr_ros.training.TrainingConfig); every
# key is listed with its default and an unknown key is an error. The whole file is written into
# the trained checkpoint. Override one value with `--set name=value`.
optimizer: null             # sgd or adam; null: by trainable (aggregation and fusion adam, all sgd)
lr: null                    # null: by trainable (aggregation 0.001, fusion 0.0001, all 0.0001)
momentum: 0.9               # sgd only
weight_decay: null          # null: by trainable (aggregation 0, fusion 0, all 0.001)
lr_step_epochs: 5           # StepLR: lr *= lr_gamma every this many epochs
lr_gamma: 0.5
epochs: 30
queries_per_step: 4
negatives_per_query: 10     # hard negatives per query ...
candidate_negatives: 1000   # ... mined from this many candidates
cache_refresh_queries: 1000 # descriptors of the mining pool are recomputed every this many queries
margin: 0.1                 # triplet ranking loss margin
positive_radius_m: 25.0     # lambda: potential positives within
negative_radius_m: 75.0     # delta: negatives beyond
recall_radius_m: 75.0       # validation: a retrieval is correct within
patience: 10                # early stopping: epochs without a better validation Recall@5
seed: 0
pca_dim: 4096               # PCA-whitening fitted at the end; 0 = none
pca_max_recall_loss: 0.01   # ... and kept only if validation Recall@1 drops by at most this
trainable: all              # all; fusion (conv5_x + lateral fusion + head on cached S1/S2); aggregation (NetVLAD + DRW on cached maps)
database_traverse: null     # null: the first traverse of each set (--train / --validate order)
descriptor_batch: 16
kmeans_images: 500          # NetVLAD centroid initialization
kmeans_per_image: 100
augment_copies: 0           # photometric/event-augmented copies of each training keyframe (extra queries)
time_budget_s: 0.0          # > 0: no epoch is started that would end past this many seconds of epochs

# @package model.net.semantic_map
# Semantic map, late fusion (paper IV-A.4): FC with three layers of 30 on n_t.
_target_: semdrive.models.semantic_map.SemanticMapEncoder
feature_dim: ${model.net.feature_dim}
hidden: [30, 30, 30]

"""Road map from OSM, HMM map matching, semantic map features and visual map renders."""

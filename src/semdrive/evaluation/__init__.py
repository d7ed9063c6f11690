"""Section V of the paper: scoring trained models on the test split and reporting them.

``predict`` tabulates a model's predictions against the human, ``metrics`` turns the table
into A_delta, A_v, H and the tolerance bands, ``drivelets`` holds the stored clusters of H,
``run`` is the ``clusters`` and ``evaluate`` stages, ``ablation`` the feature-group
ablation, ``report`` the Table II and figures rebuilt from MLflow.
"""

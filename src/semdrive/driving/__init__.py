"""Closed-loop driving: the trained models (and reference drivers) take the wheel in the
simulated world, and each drive is scored (route completion, infractions, interventions)."""

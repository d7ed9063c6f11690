"""Sequence samples: semantic feature encoding, WebDataset shards and the DataModule."""

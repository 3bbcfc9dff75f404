"""The paper's pure pieces, no I/O: atomic actions, the action grammar, HPAC, records and the VLN
history frames, NaVIDA's prompts, the IDS variants, discretisation of pose tracks and replay
against ground truth."""

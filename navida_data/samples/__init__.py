"""Training samples: IDS triplets and chunked VLN samples, with NaVIDA's prompts."""

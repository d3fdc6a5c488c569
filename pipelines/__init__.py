"""The pipeline runner: typed configs, fingerprinted, cached, resumable stages."""

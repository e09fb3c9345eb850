"""Model family (filled in by its owner); registers its variants on import."""

"""The yardstick: a seeded synthetic test set rendered from the catalog, and its tables."""

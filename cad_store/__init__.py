"""cad_store: meshes, metadata and the render cache (onboarding side of the system)."""

"""Pipeline stages run by workers (decode, detect, pose, retrieve, fit)."""

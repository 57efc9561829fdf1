"""cadpose front end: settings, schemas and errors shared by every package, plus the CLI.

This package never imports torch, pyrender or cv2 at module level.
"""

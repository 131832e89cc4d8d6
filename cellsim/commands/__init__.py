"""Sub-commands of the ``cellsim`` CLI, one module each, registered by :mod:`cellsim.cli`.

A module defines ``register(subparsers)`` that adds its parser and sets ``func`` to a function
taking the parsed ``argparse.Namespace`` and returning an exit code. Heavy imports (torch, cv2,
pygame, ray, matplotlib) happen inside that function, never at module import.
"""

"""``rspu eval``: score tracks and masks against ground truth. The scoring library
(rspu.evaluate) carries its own command line, so that it stays one file."""

from ..evaluate import add_arguments, main

__all__ = ["add_arguments", "main"]

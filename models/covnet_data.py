"""Compatibility name for `file_sha256`, which lives in `models.version`.

`models.perception` (torch backend) and `models.switcher` (`export_switcher_npz`) still import it from here;
CovNet labelling itself is offline code and moved to `models.training.covnet_data`. Delete this module once
those two import `file_sha256` from `models.version`.
"""

from models.version import file_sha256

__all__ = ["file_sha256"]

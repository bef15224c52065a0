"""The paper's four training losses (§III-E), each a pure function."""

from v2r.losses.action import action_accuracy, action_ce, expected_bin_error
from v2r.losses.siglip import siglip_loss
from v2r.losses.tcc import tcc_loss

__all__ = ["action_ce", "action_accuracy", "expected_bin_error", "siglip_loss", "tcc_loss"]

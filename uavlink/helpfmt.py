"""The ``--help`` formatter of every uavlink subcommand: each option shows its default.

argparse's ArgumentDefaultsHelpFormatter, except that it adds nothing when the default is None or
False (a flag, or a value taken from elsewhere: the help text then says where) or when the help
already names its default.
"""

from __future__ import annotations

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)

"""The ``synthetic`` reader: a helmet walk generated on the fly (``--input synthetic:walk``)."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.synthetic.reader import SyntheticReader


@hookimpl
def fusionkit_register_readers() -> list[type]:
    return [SyntheticReader]

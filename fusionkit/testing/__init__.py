"""Testing support for fusionkit and for plugin authors.

* :mod:`fusionkit.testing.streams`: deterministic synthetic records of every built-in stream type.
* :mod:`fusionkit.testing.contract`: the checks every registered node plugin must pass.
* :mod:`fusionkit.testing.pytest_plugin`: fixtures (``fk_registry``, ``fk_pipeline``, ``shared_data``),
  loaded automatically by pytest once fusionkit is installed (entry point ``pytest11``).
"""

from fusionkit.testing.contract import check_node_contract
from fusionkit.testing.streams import synthetic_records

__all__ = ["check_node_contract", "synthetic_records"]

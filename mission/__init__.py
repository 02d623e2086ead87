"""Pure planning core: scenarios, terrain, path cost, optimizers, multi-UAV and local planning.

No sockets, no asyncio, no file I/O beyond the scenario and plan loaders.
"""

__version__ = "0.1.0"

"""A driver's reader in its own process: the shared-memory rings (`ring`), what crosses the
control pipe (`wire`), the reader process (`child`, run as `python -m device.reader`) and the
parent's side (`parent`). `device.driver.Driver(..., reader="process")` uses them; a user only
meets `PortProvider` (a port looked up anew on every connect, for a reader process)."""

from device.reader.wire import PortProvider

__all__ = ["PortProvider"]

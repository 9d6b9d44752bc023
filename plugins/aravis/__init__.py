"""The ``aravis`` camera: a GenICam camera (GigE Vision, USB3 Vision) through the Aravis library,
reached from Python through PyGObject. One module per concern: ``plugin`` (settings,
registration, the lazy import of ``gi``), ``device`` (opening a camera and setting its
features), ``buffers`` (the buffer pool and zero-copy frames), ``camera`` (grab, timeouts,
reconnect, close). Nothing here imports ``gi`` at import time, so ``dropwatch plugins`` lists
the type without PyGObject installed."""

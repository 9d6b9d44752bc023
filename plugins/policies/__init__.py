"""First-party correction policies (the ``correction:`` section's ``type``)."""

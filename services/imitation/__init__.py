"""imitation: demonstration recording, pause detection, goal emulation (paper section 3)."""

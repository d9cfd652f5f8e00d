"""SDE scheme plugins (kernels K_n^h)."""

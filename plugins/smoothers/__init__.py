"""Built-in smoother plugins: rts, ffbs, fixed_lag (docs/method.md#smoothers)."""

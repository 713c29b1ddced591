# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Design studies, headless: scenarios, the compiled closed loop, sweeps, Monte Carlo, Dask clusters, reports and campaigns."""

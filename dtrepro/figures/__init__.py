"""One module per paper figure. Each reads artifacts only (Agg backend, PNG + PDF)."""

import matplotlib

matplotlib.use("Agg")

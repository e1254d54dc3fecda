"""Machine description printed with every benchmark (ratios are only compared within one run)."""
import os
import platform

import torch


def machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__}

from __future__ import annotations

import torch

from tests import fake_envs

fake_envs.register()
torch.set_num_threads(1)

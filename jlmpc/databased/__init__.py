"""Chapter 10: the data-based policy (10.8)-(10.10) and the local data-based policy
(10.11)-(10.12) on stored closed-loop data (docs/DATABASED.md).

    data = policy_data(memory)                 # (10.3)-(10.5), flat samples
    step = data_policy(data, x)                # one state, JAX (jit / vmap / grad)
    steps = data_policy_batch(data, X)         # B states, one call
    policy = HostDataPolicy(data)              # host loop, persistent DAQP model
    env = envelope(data); envelope_policy(env, X)   # fixed data: facets once, then a matmul
    local = local_data(x, states, inputs, cost, length, K, weight)   # K^j(x) of (10.11)
"""

from jlmpc.databased._data import PolicyData as PolicyData
from jlmpc.databased._data import local_data as local_data
from jlmpc.databased._data import local_data_host as local_data_host
from jlmpc.databased._data import local_indices_host as local_indices_host
from jlmpc.databased._data import policy_data as policy_data
from jlmpc.databased._envelope import Envelope as Envelope
from jlmpc.databased._envelope import envelope as envelope
from jlmpc.databased._envelope import envelope_policy as envelope_policy
from jlmpc.databased._host import HostDataPolicy as HostDataPolicy
from jlmpc.databased._policy import DataStep as DataStep
from jlmpc.databased._policy import data_policy as data_policy
from jlmpc.databased._policy import data_policy_batch as data_policy_batch
from jlmpc.databased._policy import envelope_cost as envelope_cost
from jlmpc.databased._policy import envelope_lp as envelope_lp

__all__ = [
    "DataStep", "Envelope", "HostDataPolicy", "PolicyData", "data_policy", "data_policy_batch",
    "envelope", "envelope_cost", "envelope_lp", "envelope_policy", "local_data",
    "local_data_host", "local_indices_host", "policy_data",
]

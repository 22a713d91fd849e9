"""ConnectorV2 pieces: agent index and RSP's preference target."""

from rsp_rllib.connectors.agent_index import AgentIndexConnector
from rsp_rllib.connectors.preference_target import PreferenceTargetConnector

__all__ = ["AgentIndexConnector", "PreferenceTargetConnector"]

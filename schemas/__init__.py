"""What flows: every message type, the mission file, and the topic registry."""
from schemas.header import Header
from schemas.message import MESSAGE_TYPES, Message, message_type
from schemas import robot, sensors, std  # noqa: F401  (register the standard types)

__all__ = ["Header", "Message", "MESSAGE_TYPES", "message_type"]

"""The error tree of the shared library; services map these to error replies at the edge.

ScaffoldError
├── ConfigError              a configuration value is invalid (names the field)
├── CodecError               a payload cannot be decoded or fails its schema (names the field)
├── RequestError             raised by a handler; becomes an error reply {code, message, field}
│   ├── BadRequest           malformed, wrong type or shape            code "bad_request"
│   ├── Impossible           well formed but cannot be done            code "impossible"
│   ├── NotReady             a prerequisite is missing                 code "not_ready"
│   ├── Busy                 another activity holds the resource       code "busy"
│   └── Internal             a handler raised unexpectedly             code "internal"
├── RemoteError              client side: a service answered with an error reply
│   ├── ServiceGone          the answering service's liveliness ended mid-request
│   └── AnswerConflict       more than one answerer, or not the registered service
└── BusTimeout               client side: nobody answered in time
"""

from __future__ import annotations


class ScaffoldError(Exception):
    """Base of every error the project raises on purpose."""


class ConfigError(ScaffoldError):
    """A configuration value is invalid."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class CodecError(ScaffoldError):
    """A payload could not be decoded, or does not match its schema."""

    def __init__(self, message: str, field: str = "payload") -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class RequestError(ScaffoldError):
    """An error that a request handler turns into an error reply."""

    code = "error"

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message

    def to_reply(self) -> dict:
        return {"code": self.code, "message": self.message, "field": self.field}


class BadRequest(RequestError):
    code = "bad_request"


class Impossible(RequestError):
    code = "impossible"


class NotReady(RequestError):
    code = "not_ready"


class Busy(RequestError):
    code = "busy"


class Internal(RequestError):
    """A handler failed unexpectedly; the service logs the traceback and keeps serving."""

    code = "internal"


class RemoteError(ScaffoldError):
    """A service replied with an error; carries its code, message and field."""

    def __init__(self, code: str, message: str, field: str | None = None, key: str = "") -> None:
        where = f" (field {field})" if field else ""
        super().__init__(f"{code}: {message}{where}" + (f" [{key}]" if key else ""))
        self.code = code
        self.message = message
        self.field = field
        self.key = key


class ServiceGone(RemoteError):
    """The service a request went to dropped its liveliness token before replying: the
    request fails at once, and an idempotent one may be retried once the service is back."""

    def __init__(self, service: str, key: str) -> None:
        super().__init__("gone", f"{service} went away while answering {key}", None, key)
        self.service = service


class AnswerConflict(RemoteError):
    """A reply came from more than one answerer, or from a session that is not the one
    registered (by its liveliness token) for the key's service: a possible hijack."""

    def __init__(self, message: str, key: str) -> None:
        super().__init__("conflict", message, None, key)


class BusTimeout(ScaffoldError):
    """No reply arrived in time, or no service answers the key."""

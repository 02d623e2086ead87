"""The state-machine contract shared by all protocol clients, plus small combinators."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

from companion.dialect import Message
from companion.framing import Packed

T = TypeVar("T")


@dataclass(frozen=True)
class Addressing:
    """Who talks to whom: our own system/component ids and the target vehicle's."""

    own_system: int
    own_component: int
    target_system: int
    target_component: int = 1

    def __post_init__(self) -> None:
        for name in ("own_system", "target_system"):
            v = getattr(self, name)
            if not 1 <= v <= 255:
                raise ValueError(f"{name} must be in 1..255, got {v}")
        for name in ("own_component", "target_component"):
            v = getattr(self, name)
            if not 0 <= v <= 255:
                raise ValueError(f"{name} must be in 0..255, got {v}")

    def from_target(self, msg: Message) -> bool:
        """True when ``msg`` was sent by the target system."""
        return msg.get_srcSystem() == self.target_system

    def addressed_to_us(self, msg: Message) -> bool:
        """True when ``msg`` comes from the target and is addressed to us (or broadcast)."""
        if not self.from_target(msg):
            return False
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.own_system) and tc in (0, self.own_component)


class ProtocolError(Exception):
    """Base class of the typed errors protocol machines raise from ``outcome()``."""


class ProtocolTimeout(ProtocolError, TimeoutError):
    """The peer did not answer within the timeouts and retries."""


class Machine(ABC, Generic[T]):
    """A protocol client as a pure state machine.

    ``message_types`` names the incoming message types the machine wants (the driver may
    filter on them). All times are seconds on the driver's clock. While not ``done`` the
    machine always has a ``deadline``.
    """

    message_types: ClassVar[frozenset[str]] = frozenset()
    frame_ids: ClassVar[frozenset[int]] = frozenset()
    """Message ids :meth:`handle_payload` may take before they are decoded (a fast path for
    the messages of a transfer's round trips; empty: every message goes to :meth:`handle`)."""

    def __init__(self) -> None:
        self.deadline: float | None = None
        self.done = False
        self._result: Any = None
        self._error: BaseException | None = None

    @abstractmethod
    def start(self, now: float) -> list[Message]:
        """Begin; returns the first messages to send."""

    @abstractmethod
    def handle(self, msg: Message, now: float) -> list[Message]:
        """Feed one received message; returns messages to send."""

    @abstractmethod
    def poll(self, now: float) -> list[Message]:
        """Called at or after ``deadline``; handles timeouts and periodic sends."""

    def handle_payload(
        self, msgid: int, src_system: int, payload: bytes, now: float
    ) -> list[Message | Packed] | None:
        """Feed one received message of an id in :attr:`frame_ids` as its raw payload (full
        length, wire order, checksum already checked), from ``src_system``; returns what to
        send, as :meth:`handle` would. ``None`` declines (the machine is unchanged, and the
        message is decoded and given to :meth:`handle`). By default every message is
        declined."""
        return None

    def wants(self, msg: Message) -> bool:
        return msg.get_type() in self.message_types

    def outcome(self) -> T:
        """The result; raises the machine's error if it failed. Only valid once ``done``."""
        if not self.done:
            raise RuntimeError(f"{type(self).__name__} has not finished")
        if self._error is not None:
            raise self._error
        return self._result

    @property
    def failed(self) -> bool:
        return self.done and self._error is not None

    def _finish(self, result: Any = None) -> list[Message]:
        self.done = True
        self.deadline = None
        self._result = result
        return []

    def _fail(self, error: BaseException) -> list[Message]:
        self.done = True
        self.deadline = None
        self._error = error
        return []


class Chain(Machine[list[Any]]):
    """Runs machines one after the other; each step is built by a factory called with the
    previous outcomes when it starts (so steps can depend on earlier results). Fails with the
    first failing step's error. The outcome is the list of step outcomes."""

    def __init__(self, steps: Iterable[Callable[[list[Any]], Machine[Any]]]) -> None:
        super().__init__()
        self._factories = list(steps)
        self._index = -1
        self._current: Machine[Any] | None = None
        self._outcomes: list[Any] = []

    @property
    def step(self) -> Machine[Any] | None:
        """The machine running now."""
        return self._current

    def wants(self, msg: Message) -> bool:
        return self._current is not None and self._current.wants(msg)

    @property
    def message_types(self) -> frozenset[str]:  # type: ignore[override]
        return self._current.message_types if self._current is not None else frozenset()

    def start(self, now: float) -> list[Message]:
        return self._advance(now)

    def _advance(self, now: float) -> list[Message]:
        out: list[Message] = []
        while True:
            cur = self._current
            if cur is not None and not cur.done:
                self.deadline = cur.deadline
                return out
            if cur is not None:
                try:
                    self._outcomes.append(cur.outcome())
                except BaseException as exc:
                    self._current = None
                    return out + self._fail(exc)
            self._index += 1
            if self._index >= len(self._factories):
                self._current = None
                return out + self._finish(list(self._outcomes))
            self._current = self._factories[self._index](list(self._outcomes))
            out += self._current.start(now)

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self._current is None or self.done:
            return []
        out = self._current.handle(msg, now) if self._current.wants(msg) else []
        return out + self._advance(now)

    def poll(self, now: float) -> list[Message]:
        if self._current is None or self.done:
            return []
        out = self._current.poll(now)
        return out + self._advance(now)


class WaitFor(Machine[Message]):
    """Waits until a received message satisfies ``predicate``; fails with
    :class:`ProtocolTimeout` (saying ``what``) after ``timeout_s``."""

    def __init__(
        self,
        types: Iterable[str],
        predicate: Callable[[Message], bool],
        *,
        timeout_s: float,
        what: str,
    ) -> None:
        super().__init__()
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self._types = frozenset(types)
        self._predicate = predicate
        self.timeout_s = timeout_s
        self.what = what

    @property
    def message_types(self) -> frozenset[str]:  # type: ignore[override]
        return self._types

    def start(self, now: float) -> list[Message]:
        self.deadline = now + self.timeout_s
        return []

    def handle(self, msg: Message, now: float) -> list[Message]:
        if not self.done and self._predicate(msg):
            return self._finish(msg)
        return []

    def poll(self, now: float) -> list[Message]:
        if not self.done and self.deadline is not None and now >= self.deadline:
            return self._fail(
                ProtocolTimeout(f"timed out after {self.timeout_s:g} s waiting for {self.what}")
            )
        return []

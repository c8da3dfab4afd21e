"""Who a piece of work is done for: the name of the token behind the request that caused it.

The request guard sets :data:`current_actor` for the length of an authenticated request;
everything the request starts inherits it (asyncio tasks copy the context they are created
in, worker threads of sync routes get a copy), so a route update's plan, its dispatch and the
pilot's first gotos are written to the command log under the name of whoever posted it. Work
the service starts on its own (a re-plan after a lost vehicle, a failsafe's hold) runs outside
any request and is recorded as :data:`SERVICE_ACTOR`. Never a token value: names only.
"""

from __future__ import annotations

from contextvars import ContextVar

#: The actor of work no request asked for. Parentheses cannot occur in a token's name, so no
#: token can pass for the service.
SERVICE_ACTOR = "(service)"

current_actor: ContextVar[str | None] = ContextVar("paradeguard_actor", default=None)


def actor_name() -> str:
    """The current actor's name, or :data:`SERVICE_ACTOR` outside any request."""
    return current_actor.get() or SERVICE_ACTOR

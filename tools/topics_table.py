"""Markdown table of every topic (the README's table is generated from this)."""

from __future__ import annotations

from messages import keys


def topics_markdown(domain: int = 0) -> str:
    rows = [
        "| Topic | Key expression | Type | Rate (sim) | Publisher | Subscribers |",
        "|---|---|---|---|---|---|",
    ]
    for t in keys.TOPICS:
        name = t.name.replace("{camera}", "fixed")
        rows.append(
            f"| `{t.name}` | `{keys.key_for(name, t.msgtype, domain)}` | `{t.msgtype}` | "
            f"{t.rate} | {t.publisher} | {t.subscribers} |"
        )
    return "\n".join(rows) + "\n"


def print_topics(domain: int = 0) -> int:
    print(topics_markdown(domain), end="")
    return 0

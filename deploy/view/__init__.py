"""The browser view of a run: a live page over the async client, or a replay of a record.json."""

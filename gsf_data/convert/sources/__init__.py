"""Readers of each input kind, all yielding `gsf_data.convert.messages.LogMessage`s."""

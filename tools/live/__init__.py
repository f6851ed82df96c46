"""The live view: a page in the browser that shows a tuning session as it runs (hub, server,
replay of a finished session folder). Standard library only: http.server and server-sent events."""

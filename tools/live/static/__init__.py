"""The live page and its script (package data: index.html, live.js)."""

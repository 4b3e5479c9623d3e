"""The HTTP gateway. Never imports torch or mate_engine: it starts fast and its image stays small."""

"""The landing page is well-formed where browsers are strict (issue 11, item 5): no link
nested in a link (a browser closes the outer one early and spills the card's text out of
it) and an icon of its own (no 404 for /favicon.ico in every tab)."""

from __future__ import annotations

from html.parser import HTMLParser


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.open_links = 0
        self.nested: list[str] = []
        self.icons: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "a":
            if self.open_links:
                self.nested.append(a.get("href", ""))
            self.open_links += 1
        elif tag == "link" and "icon" in (a.get("rel") or "").split():
            self.icons.append(a.get("href") or "")

    def handle_endtag(self, tag):
        if tag == "a":
            self.open_links = max(0, self.open_links - 1)


def test_landing_page_has_no_nested_links_and_an_icon(api):
    r = api.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    links = _Links()
    links.feed(r.text)
    assert links.nested == [], f"links inside links: {links.nested}"
    assert links.open_links == 0  # every <a> closed
    for href in ("/scene/", "/docs", "/api/scenarios", "/openapi.json"):
        assert f'href="{href}"' in r.text
    assert len(links.icons) == 1
    icon = links.icons[0]
    assert icon.startswith("data:image/svg+xml,") and "%3Csvg" in icon

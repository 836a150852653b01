//! Finds the line of a field in the TOML text (through `toml_edit`'s spans), so validation
//! errors found after deserialising still point at the line.

use toml_edit::{ArrayOfTables, ImDocument, Item, Table, Value};

#[derive(Clone, Debug)]
pub enum Seg {
    Key(String),
    Index(usize),
}

impl From<&str> for Seg {
    fn from(s: &str) -> Seg {
        Seg::Key(s.to_string())
    }
}

pub struct Locator<'a> {
    text: &'a str,
    doc: Option<ImDocument<&'a str>>,
}

enum Node<'d> {
    Table(&'d Table),
    Aot(&'d ArrayOfTables),
    Value(&'d Value),
}

fn of_item(i: &Item) -> Option<Node<'_>> {
    match i {
        Item::Table(t) => Some(Node::Table(t)),
        Item::ArrayOfTables(a) => Some(Node::Aot(a)),
        Item::Value(v) => Some(Node::Value(v)),
        Item::None => None,
    }
}

impl<'a> Locator<'a> {
    pub fn new(text: &'a str) -> Self {
        Locator {
            text,
            doc: ImDocument::parse(text).ok(),
        }
    }

    /// Line (1-based) of the deepest part of `path` that exists in the file.
    pub fn line(&self, path: &[Seg]) -> Option<usize> {
        let doc = self.doc.as_ref()?;
        let mut node = Node::Table(doc.as_table());
        let mut best: Option<usize> = None;
        for seg in path {
            let (span, next) = match (&node, seg) {
                (Node::Table(t), Seg::Key(k)) => (
                    t.key(k)
                        .and_then(|k| k.span())
                        .or_else(|| t.get(k).and_then(|i| i.span())),
                    t.get(k).and_then(of_item),
                ),
                (Node::Value(Value::InlineTable(t)), Seg::Key(k)) => {
                    (t.key(k).and_then(|k| k.span()), t.get(k).map(Node::Value))
                }
                (Node::Aot(a), Seg::Index(i)) => {
                    let t = a.get(*i);
                    (t.and_then(|t| t.span()), t.map(Node::Table))
                }
                (Node::Value(Value::Array(a)), Seg::Index(i)) => {
                    let v = a.get(*i);
                    (v.and_then(|v| v.span()), v.map(Node::Value))
                }
                _ => (None, None),
            };
            if let Some(s) = span {
                best = Some(s.start);
            }
            match next {
                Some(n) => node = n,
                None => break,
            }
        }
        best.map(|o| self.text[..o.min(self.text.len())].matches('\n').count() + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_keys_in_tables_arrays_of_tables_and_inline_tables() {
        let text =
            "a = 1\n[cam]\nx = 2\n\n[[s]]\nt = 1\n\n[[s]]\nt = 2\nfile = \"f\"\nv = [1,\n 2]\n";
        let l = Locator::new(text);
        assert_eq!(l.line(&["cam".into(), "x".into()]), Some(3));
        assert_eq!(
            l.line(&[Seg::from("s"), Seg::Index(1), Seg::from("file")]),
            Some(10)
        );
        assert_eq!(
            l.line(&[Seg::from("s"), Seg::Index(1), Seg::from("v"), Seg::Index(1)]),
            Some(12)
        );
    }
}

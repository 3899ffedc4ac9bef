//! all-MiniLM-L6-v2: embedding one short phrase, tokenizing included (needs models/minilm from
//! scripts/fetch-minilm.sh, or $LERNR_MINILM; skipped without it).

use criterion::{criterion_group, criterion_main, Criterion};
use lernr::models::minilm::{MiniLmTextTower, DEFAULT_MINILM_DIR};

fn bench(c: &mut Criterion) {
    let dir = std::env::var("LERNR_MINILM")
        .unwrap_or_else(|_| format!("{}/{DEFAULT_MINILM_DIR}", env!("CARGO_MANIFEST_DIR")));
    let Ok(tower) = MiniLmTextTower::load(&dir) else {
        eprintln!("skipping: no MiniLM in {dir} (run scripts/fetch-minilm.sh)");
        return;
    };
    c.bench_function("minilm_text_short", |b| {
        b.iter(|| tower.embed_texts(&["a cup of coffee"]).unwrap())
    });
    // The two parts of it: WordPiece tokenizing, and the 6-layer forward pass of its token ids.
    c.bench_function("minilm_tokenize_short", |b| {
        b.iter(|| tower.tokenizer.encode("a cup of coffee").unwrap())
    });
    let ids = tower.tokenizer.encode("a cup of coffee").unwrap();
    c.bench_function("minilm_forward_short", |b| {
        b.iter(|| {
            tower
                .model
                .embed_token_ids(std::slice::from_ref(&ids))
                .unwrap()
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);

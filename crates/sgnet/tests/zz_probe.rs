use sgnet::verify::Verifier;
use sgnet::Rigid;

#[test]
#[ignore]
fn gt_scores() {
    let list = std::env::var("PAIRS").unwrap();
    for d in list.split_whitespace() {
        let dir = std::path::Path::new(d);
        let (t, s) = sgnet::evaluate::load_pair(dir).unwrap();
        let gt = Rigid::from_rows(&sgnet_io::read_transform(dir.join("gt.txt")).unwrap()).orthonormalized();
        let v = Verifier::new(&s, &t).unwrap();
        let (_, a) = v.polish(&gt);
        eprintln!(
            "{d}: GT polished conf {:.3} reported {:.3} fit {:.3} thick {:.2} fs {:?}",
            a.confidence,
            a.reported(),
            a.fitness,
            a.overlap_thickness,
            a.free_space_violation
        );
    }
}

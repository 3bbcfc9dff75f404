from navida_data.cli.main import main

main()
